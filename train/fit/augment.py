"""Random rigid-motion and mirror-image augmentation of prepared windows (named training options).

A rotation of the whole world by an angle φ turns every map-axes input of a window by φ: the
dynamics' positions and velocities exactly, the nodes' relative x, y (``RelativeXY.SIGNED``:
clip(d, ±20 m) / 20) exactly where both components stay within ±20 m, and approximately (rotated,
then clipped again) for offsets beyond 20 m along an axis, which the box clip has already
distorted. Speeds, sizes, masks and the graph do not change. Translations change no input
(every position is relative to the target), so a random rotation is the whole of a rigid motion.
A heading frame (``FeatureFrame``) makes this augmentation a no-op by construction.

A mirror image of the world (``Augmentation.MIRROR``, beyond the paper) is no rigid motion: it
negates every lateral input — y offsets, y positions and velocities — in map axes and in both
heading frames alike, and changes nothing else (speeds, sizes, the map context's distances, the
graph: all are distances). Trained with it, a model treats left- and right-hand traffic as one, so
it gives up the side the traffic comes from for twice the street geometries seen per scene.
Columns after the node layout's (the target's map context) are distances and arc lengths along
lanes and never change. The driving-side column (``PreprocessConfig.driving_side``), last when
present, is flipped (0 ↔ 1): the mirror image of right-hand traffic is left-hand traffic.

Which columns are lateral follows from the windows' ``PreprocessConfig`` (its node layout and
driving side), never from the width of the arrays, and windows of another width are refused.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Callable

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import DrivingSide, DynamicsFrame, PreprocessConfig, RelativeXY
from graphsim.runtime.preprocessing.inputs import GraphInputs

# (x, y) columns of each node layout, keyed by its width: the five 7-value sections' relative x, y, or
# the location-only node's two values; the map context's columns after them are distances
_LAYOUT_XY_COLUMNS = {35: tuple((7 * s + 2, 7 * s + 3) for s in range(5)), 2: ((0, 1),)}
_DYNAMICS_XY_COLUMNS = ((0, 1), (2, 3))  # [x, y, vx, vy]: the position and the velocity pair

Augment = Callable[[GraphInputs, np.random.Generator], GraphInputs]


class Augmentation(enum.Enum):
    """Training-time augmentation of the windows."""

    NONE = "none"
    ROTATION = "rotation"  # a uniform random rotation of the world per window and step
    MIRROR = "mirror"  # the world's mirror image for a random half of the windows per step


def _xy_columns(inputs: GraphInputs, preprocess: PreprocessConfig, what: str) -> tuple[tuple[int, int], ...]:
    q = inputs.nodes.shape[-1]
    if q != preprocess.num_node_features:
        raise GraphsimInputError(
            f"{what} augmentation: the windows have {q} node features, their preprocessing gives "
            f"{preprocess.num_node_features}"
        )
    return _LAYOUT_XY_COLUMNS[preprocess.num_layout_features]


def _rotate(x: np.ndarray, y: np.ndarray, c: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return c * x - s * y, s * x + c * y


def rotate_windows(inputs: GraphInputs, angle_rad: np.ndarray, preprocess: PreprocessConfig) -> GraphInputs:
    """``inputs`` (P windows, prepared with ``preprocess``) as seen in a world rotated by ``angle_rad`` (P,).

    Raises:
        GraphsimInputError: The windows' node width is not ``preprocess``'s.
    """
    columns = _xy_columns(inputs, preprocess, "rotation")
    c = np.cos(angle_rad).astype(np.float32)
    s = np.sin(angle_rad).astype(np.float32)
    nodes = inputs.nodes.copy()
    cn, sn = c[:, None, None], s[:, None, None]
    for cx, cy in columns:
        x, y = _rotate(nodes[..., cx], nodes[..., cy], cn, sn)
        nodes[..., cx], nodes[..., cy] = np.clip(x, -1.0, 1.0), np.clip(y, -1.0, 1.0)
    dyn = {}
    cd, sd = c[:, None], s[:, None]
    for name in ("ped_dynamics", "ego_dynamics"):
        d = getattr(inputs, name).copy()
        for cx, cy in _DYNAMICS_XY_COLUMNS:
            d[..., cx], d[..., cy] = _rotate(d[..., cx], d[..., cy], cd, sd)
        dyn[name] = d
    return dataclasses.replace(inputs, nodes=nodes, **dyn)


def mirror_windows(inputs: GraphInputs, flip: np.ndarray, preprocess: PreprocessConfig) -> GraphInputs:
    """``inputs`` (P windows, prepared with ``preprocess``) with the windows where ``flip`` (P,) bool is
    set seen in the mirrored world.

    The mirror is about the frame's x axis (y ↦ -y); every other reflection of the world differs
    from it by a rotation, which the heading frames remove.

    Raises:
        GraphsimInputError: The windows' node width is not ``preprocess``'s.
    """
    columns = _xy_columns(inputs, preprocess, "mirror")
    flip = np.asarray(flip, dtype=bool)
    sign = np.where(flip, np.float32(-1.0), np.float32(1.0))
    nodes = inputs.nodes.copy()
    for _, cy in columns:
        nodes[..., cy] *= sign[:, None, None]
    if preprocess.driving_side is not DrivingSide.NONE:  # the last column, on the target node only
        nodes[flip, :, 0, -1] = 1.0 - nodes[flip, :, 0, -1]
    dyn = {}
    for name in ("ped_dynamics", "ego_dynamics"):
        d = getattr(inputs, name).copy()
        for _, cy in _DYNAMICS_XY_COLUMNS:
            d[..., cy] *= sign[:, None]
        dyn[name] = d
    return dataclasses.replace(inputs, nodes=nodes, **dyn)


def augmenter(kind: Augmentation, preprocess: PreprocessConfig) -> Augment | None:
    """The per-batch augmentation ``kind`` of windows prepared with ``preprocess`` (None: none).

    The returned function draws its randomness from the generator it is given: a rotation angle, or
    a fair coin for the mirror, per window.

    Raises:
        GraphsimInputError: ``preprocess`` has inputs the augmentation cannot move exactly: relative
            x, y other than ``signed``, or global dynamics.
    """
    if kind is Augmentation.NONE:
        return None
    if preprocess.relative_xy is not RelativeXY.SIGNED or preprocess.dynamics_frame is DynamicsFrame.GLOBAL:
        raise GraphsimInputError(f"{kind.value} augmentation needs relative_xy 'signed' and target_relative dynamics")
    if kind is Augmentation.ROTATION:
        return lambda batch, rng: rotate_windows(batch, rng.uniform(0.0, 2 * np.pi, batch.num_targets), preprocess)
    return lambda batch, rng: mirror_windows(batch, rng.random(batch.num_targets) < 0.5, preprocess)
