"""Random rigid-motion augmentation of prepared windows (a named training option).

A rotation of the whole world by an angle φ turns every map-axes input of a window by φ: the
dynamics' positions and velocities exactly, the nodes' relative x, y (``RelativeXY.SIGNED``:
clip(d, ±20 m) / 20) exactly where both components stay within ±20 m, and approximately (rotated,
then clipped again) for offsets beyond 20 m along an axis, which the box clip has already
distorted. Speeds, sizes, masks and the graph do not change. Translations change no input
(every position is relative to the target), so a random rotation is the whole of a rigid motion.
A heading frame (``FeatureFrame``) makes this augmentation a no-op by construction.
"""

from __future__ import annotations

import dataclasses
import enum

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.inputs import GraphInputs

_XY_COLUMNS = {35: [(7 * s + 2, 7 * s + 3) for s in range(5)], 2: [(0, 1)]}


class Augmentation(enum.Enum):
    """Training-time augmentation of the windows."""

    NONE = "none"
    ROTATION = "rotation"  # a uniform random rotation of the world per window and step


def _rotate(x: np.ndarray, y: np.ndarray, c: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return c * x - s * y, s * x + c * y


def rotate_windows(inputs: GraphInputs, angle_rad: np.ndarray) -> GraphInputs:
    """``inputs`` (P windows) as seen in a world rotated by ``angle_rad`` (P,).

    Raises:
        GraphsimInputError: A node layout other than the 35-value or 2-value one.
    """
    q = inputs.nodes.shape[-1]
    if q not in _XY_COLUMNS:
        raise GraphsimInputError(f"rotation augmentation supports 35 or 2 node features, got {q}")
    c = np.cos(angle_rad).astype(np.float32)
    s = np.sin(angle_rad).astype(np.float32)
    nodes = inputs.nodes.copy()
    cn, sn = c[:, None, None], s[:, None, None]
    for cx, cy in _XY_COLUMNS[q]:
        x, y = _rotate(nodes[..., cx], nodes[..., cy], cn, sn)
        nodes[..., cx], nodes[..., cy] = np.clip(x, -1.0, 1.0), np.clip(y, -1.0, 1.0)
    dyn = {}
    cd, sd = c[:, None], s[:, None]
    for name in ("ped_dynamics", "ego_dynamics"):
        d = getattr(inputs, name).copy()
        for cx, cy in ((0, 1), (2, 3)):
            d[..., cx], d[..., cy] = _rotate(d[..., cx], d[..., cy], cd, sd)
        dyn[name] = d
    return dataclasses.replace(inputs, nodes=nodes, **dyn)
