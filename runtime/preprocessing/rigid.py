"""Rigid motions (and mirror images) of a whole world: tracks, ego and lane map together.

What the invariance tests and the rotated-world evaluation apply: a model whose inputs live in a
heading frame (:class:`~graphsim.runtime.preprocessing.config.FeatureFrame`) must give the same probability for
a world moved by any :class:`RigidMotion`. A mirror image (``mirror=True``) is not a motion: it
turns right-hand traffic into left-hand traffic (lane point order, i.e. the direction of traffic,
is kept; the side it drives on flips).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.tracks import Frame
from graphsim.runtime.proto import pb


@dataclass(frozen=True)
class RigidMotion:
    """p ↦ R(angle) · M · p + t, with M = diag(1, -1) for a mirror image (else identity).

    Attributes:
        angle_rad: Rotation, rad counter-clockwise.
        tx_m: Translation along the map's x, m.
        ty_m: Translation along the map's y, m.
        mirror: Reflect y first (a reflection, not a rigid motion: left- vs right-hand traffic).
    """

    angle_rad: float = 0.0
    tx_m: float = 0.0
    ty_m: float = 0.0
    mirror: bool = False

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.angle_rad, self.tx_m, self.ty_m)):
            raise GraphsimInputError(f"rigid motion values must be finite: {self}")

    def points(self, xy_m: np.ndarray) -> np.ndarray:
        """(..., 2) float64 positions moved."""
        xy = np.asarray(xy_m, dtype=np.float64)
        x, y = xy[..., 0], -xy[..., 1] if self.mirror else xy[..., 1]
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        return np.stack([c * x - s * y + self.tx_m, s * x + c * y + self.ty_m], axis=-1)

    def headings(self, yaw_rad: np.ndarray) -> np.ndarray:
        """Headings (rad, counter-clockwise from +x) moved, wrapped to (-pi, pi]."""
        yaw = -np.asarray(yaw_rad, dtype=np.float64) if self.mirror else np.asarray(yaw_rad, dtype=np.float64)
        return np.angle(np.exp(1j * (yaw + self.angle_rad)))

    def velocity(self, vx: float, vy: float) -> tuple[float, float]:
        """A velocity (m/s) turned (no translation)."""
        v = dataclasses.replace(self, tx_m=0.0, ty_m=0.0).points(np.array([vx, vy]))
        return float(v[0]), float(v[1])


def move_object(obj: pb.TrackedObject, motion: RigidMotion) -> None:
    """Move one tracked object in place (position, heading, optional velocity)."""
    x, y = motion.points(np.array([obj.x, obj.y]))
    obj.x, obj.y = float(x), float(y)
    obj.yaw = float(motion.headings(np.array(obj.yaw)))
    if obj.HasField("vx") and obj.HasField("vy"):
        obj.vx, obj.vy = motion.velocity(obj.vx, obj.vy)


def move_tracks(msg: pb.TrackedObjects, motion: RigidMotion) -> pb.TrackedObjects:
    """A moved copy of a tracks frame (ego and every object)."""
    out = pb.TrackedObjects()
    out.CopyFrom(msg)
    if out.HasField("ego"):
        move_object(out.ego, motion)
    for obj in out.objects:
        move_object(obj, motion)
    return out


def _move_points(points: list[pb.Point2] | object, motion: RigidMotion) -> None:
    xy = motion.points(np.array([[p.x, p.y] for p in points]).reshape(-1, 2))
    for p, (x, y) in zip(points, xy.tolist(), strict=True):
        p.x, p.y = x, y


def move_lane_map(lane_map: pb.LaneMap, motion: RigidMotion) -> pb.LaneMap:
    """A moved copy of a lane map: centrelines, drivable areas, crosswalks.

    A mirror image reverses each polygon's winding; the rings stay valid and point order along
    a lane (the direction of traffic) is kept.
    """
    out = pb.LaneMap()
    out.CopyFrom(lane_map)
    for lane in out.lanes:
        _move_points(lane.centerline, motion)
    for poly in (*out.drivable_areas, *out.crosswalks):
        _move_points(poly.points, motion)
    return out


def move_frame(frame: Frame, motion: RigidMotion) -> Frame:
    """A moved copy of a numpy :class:`~graphsim.runtime.preprocessing.tracks.Frame`."""
    return dataclasses.replace(frame, xy_m=motion.points(frame.xy_m), yaw_rad=motion.headings(frame.yaw_rad))
