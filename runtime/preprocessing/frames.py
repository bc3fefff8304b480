"""Canonical feature frames: the axes node offsets and dynamics are expressed in.

The paper writes relative x, y (eq. 7) and the dynamics' velocities in the map's axes, so the
inputs are translation invariant but turn with the world. A heading frame
(:class:`~graphsim.runtime.preprocessing.config.FeatureFrame`) rotates every x, y pair of a target by minus an
angle that turns with the world — the target's or the ego's heading in the window's last frame —
so a rigid motion of tracks, ego and map together changes no input (up to rounding).

Why the reported heading and not the direction of motion: a standing pedestrian's velocity is
zero and its direction is noise, while trackers report a box heading for standing pedestrians
too. A reflected world (left- instead of right-hand traffic) is no rigid motion: its heading
frames are mirrored, every lateral coordinate changes sign, and the model sees the traffic
coming from the other side — which is what a model trained on right-hand traffic must not be
told is the same scene, unless it was trained to treat both alike (``augmentation: mirror``).
"""

from __future__ import annotations

import numpy as np

from graphsim.runtime.preprocessing.config import FeatureFrame
from graphsim.runtime.preprocessing.tracks import Window


def frame_angles_rad(window: Window, targets: np.ndarray, frame: FeatureFrame) -> np.ndarray | None:
    """(P,) angle of each target's frame x axis from the map's +x, rad; ``None`` for map axes.

    Args:
        window: The window (column 0 the ego); targets are observed in every frame.
        targets: (P,) int64 window columns of the targets.
        frame: Which frame.
    """
    if frame is FeatureFrame.MAP:
        return None
    last = window.yaw_rad[-1]
    if frame is FeatureFrame.TARGET_HEADING:
        return last.take(targets)
    return np.full(len(targets), last[0])


def rotate_into_frame(planes: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """x, y planes expressed in frames rotated by ``angle_rad``: R(-angle) applied per target.

    Args:
        planes: (2, P, ...) float64 x and y components (positions or velocities), map axes.
        angle_rad: (P,) frame angle of each target.

    Returns:
        (2, P, ...) float64 components along the frame's x (forward) and y (left) axes.
    """
    extra = (1,) * (planes.ndim - 2)
    c = np.cos(angle_rad).reshape(-1, *extra)
    s = np.sin(angle_rad).reshape(-1, *extra)
    x, y = planes[0], planes[1]
    out = np.empty(planes.shape)  # float64, as the products are
    np.add(c * x, s * y, out=out[0])  # into one block: np.stack's Python wrapper costs more than the arithmetic
    np.subtract(c * y, s * x, out=out[1])
    return out
