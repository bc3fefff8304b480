"""The ego pose at a tracks frame's stamp, from the recent Odometry / TF poses."""

from __future__ import annotations

import bisect
from collections import deque

from graphsim.runtime.ros2.cdr import PoseStamp


class EgoBuffer:
    """Recent ego poses by stamp; :meth:`at` resamples them like the track history does.

    Position is linearly interpolated between the poses that bracket the stamp; orientation and
    twist are the nearer pose's (a quaternion is not interpolated). Outside the buffered span the
    nearest pose holds. Poses arrive in stamp order; an older one than the newest restarts the
    buffer (a replayed bag, a restarted localisation).

    Args:
        max_poses: Poses kept (Autoware's kinematic state is 50 Hz: 128 is 2.5 s).
    """

    def __init__(self, max_poses: int = 128) -> None:
        self._poses: deque[PoseStamp] = deque(maxlen=max_poses)
        self._stamps: deque[int] = deque(maxlen=max_poses)

    def add(self, pose: PoseStamp) -> None:
        """Add a pose (a repeated stamp replaces the held one)."""
        if self._stamps and pose.stamp_ns <= self._stamps[-1]:
            if pose.stamp_ns == self._stamps[-1]:
                self._poses[-1] = pose
                return
            self.clear()
        self._poses.append(pose)
        self._stamps.append(pose.stamp_ns)

    def clear(self) -> None:
        """Forget every pose."""
        self._poses.clear()
        self._stamps.clear()

    def at(self, stamp_ns: int, max_gap_ns: int | None = None) -> PoseStamp | None:
        """The pose at ``stamp_ns`` (stamped ``stamp_ns`` when interpolated), ``None`` when empty.

        Two poses further apart than ``max_gap_ns`` are not interpolated between: the nearer one
        is returned. The age check (how far the nearest pose may be) is the caller's: a pose held
        rather than interpolated keeps its own stamp.
        """
        if not self._stamps:
            return None
        k = bisect.bisect_left(self._stamps, stamp_ns)
        if k < len(self._stamps) and self._stamps[k] == stamp_ns:
            return self._poses[k]
        if k == 0:
            return self._poses[0]
        if k == len(self._stamps):
            return self._poses[-1]
        a, b = self._poses[k - 1], self._poses[k]
        f = (stamp_ns - a.stamp_ns) / (b.stamp_ns - a.stamp_ns)
        near = a if f <= 0.5 else b
        if max_gap_ns is not None and b.stamp_ns - a.stamp_ns > max_gap_ns:
            return near
        pos = tuple(pa + f * (pb - pa) for pa, pb in zip(a.position_m, b.position_m, strict=True))
        return PoseStamp(stamp_ns, near.frame_id, near.child_frame_id, pos, near.orientation, near.twist_linear_mps)
