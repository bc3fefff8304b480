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
"""

from __future__ import annotations

import dataclasses
import enum

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import TargetMapContext, map_context_columns
from graphsim.runtime.preprocessing.inputs import GraphInputs

_LAYOUT_XY_COLUMNS = {35: [(7 * s + 2, 7 * s + 3) for s in range(5)], 2: [(0, 1)]}
# every layout with every map context's columns after it (distances: never changed), without and with
# the driving-side column last; the widths are all distinct, so a width names its layout
_XY_COLUMNS = {q + map_context_columns(c): xy for q, xy in _LAYOUT_XY_COLUMNS.items() for c in TargetMapContext}
_SIDE_WIDTHS = frozenset(q + 1 for q in _XY_COLUMNS)
_XY_COLUMNS |= {q + 1: xy for q, xy in _XY_COLUMNS.items()}
_DYNAMICS_XY_COLUMNS = ((0, 1), (2, 3))  # [x, y, vx, vy]: the position and the velocity pair


class Augmentation(enum.Enum):
    """Training-time augmentation of the windows."""

    NONE = "none"
    ROTATION = "rotation"  # a uniform random rotation of the world per window and step
    MIRROR = "mirror"  # the world's mirror image for a random half of the windows per step


def _xy_columns(inputs: GraphInputs, what: str) -> list[tuple[int, int]]:
    q = inputs.nodes.shape[-1]
    if q not in _XY_COLUMNS:
        raise GraphsimInputError(
            f"{what} augmentation supports the 35- or 2-value node layouts (with or without map context), "
            f"got {q} features"
        )
    return _XY_COLUMNS[q]


def _rotate(x: np.ndarray, y: np.ndarray, c: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return c * x - s * y, s * x + c * y


def rotate_windows(inputs: GraphInputs, angle_rad: np.ndarray) -> GraphInputs:
    """``inputs`` (P windows) as seen in a world rotated by ``angle_rad`` (P,).

    Raises:
        GraphsimInputError: A node layout other than the 35-value or 2-value one.
    """
    columns = _xy_columns(inputs, "rotation")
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


def mirror_windows(inputs: GraphInputs, flip: np.ndarray) -> GraphInputs:
    """``inputs`` (P windows) with the windows where ``flip`` (P,) bool is set seen in the mirrored world.

    The mirror is about the frame's x axis (y ↦ -y); every other reflection of the world differs
    from it by a rotation, which the heading frames remove.

    Raises:
        GraphsimInputError: A node layout other than the 35-value or 2-value one.
    """
    columns = _xy_columns(inputs, "mirror")
    flip = np.asarray(flip, dtype=bool)
    sign = np.where(flip, np.float32(-1.0), np.float32(1.0))
    nodes = inputs.nodes.copy()
    for _, cy in columns:
        nodes[..., cy] *= sign[:, None, None]
    if nodes.shape[-1] in _SIDE_WIDTHS:  # the driving side, on the target node only
        nodes[flip, :, 0, -1] = 1.0 - nodes[flip, :, 0, -1]
    dyn = {}
    for name in ("ped_dynamics", "ego_dynamics"):
        d = getattr(inputs, name).copy()
        for _, cy in _DYNAMICS_XY_COLUMNS:
            d[..., cy] *= sign[:, None]
        dyn[name] = d
    return dataclasses.replace(inputs, nodes=nodes, **dyn)
