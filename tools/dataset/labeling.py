"""Crossing labels derived from geometry, with the simulator's rule (docs/data.md, "The label").

A real log has no route, so "the ego's route" is the ego's own future trajectory in the log
(the positions it drives through later). A pedestrian is *crossing* in a frame when, while it
is inside the ego's front view (within ``front_view_half_angle_deg`` of the ego's heading and
``front_view_range_m`` of its box centre), it stands either

* on the drivable area inside the ego's path corridor: within ``corridor_half_width_m`` of
  the future trajectory, ``path_ahead_min_m``–``path_ahead_max_m`` of arc length ahead of the
  ego's front bumper, or
* inside a crosswalk polygon that the ego's path passes through in that arc-length range
  (by default only the crosswalk's part on the drivable area, :class:`CrosswalkExtent`).

As in the simulator (``graphsim.tools.sim.labels``): ``crossing_start_ns`` is the first such
frame, ``crossing_end_ns`` the last frame of that stay on the carriageway (drivable area or
crosswalk, per :class:`CrosswalkExtent`) before the pedestrian is seen off it; the front-view
span runs from the first to the last frame inside the sector; only pedestrians that enter the
front view get a label.
When the log ends before the ego has driven far enough, the path is continued straight along
the ego's last heading (``extend_path_straight``), so a pedestrian crossing in front of a car
waiting at the end of a log still counts.

Drivable-area and crosswalk tests come from :class:`graphsim.runtime.lanes.LaneIndex` (lane
footprints stand in for a map without drivable areas). Everything else is a pure function of
arrays, so each case can be checked analytically.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.lanes import LaneIndex
from graphsim.runtime.proto import pb


class CrosswalkExtent(enum.Enum):
    """Which part of a crosswalk polygon counts as the carriageway.

    Real maps draw crosswalks from kerb to kerb and beyond: Argoverse 2 polygons reach onto
    the pavement corners, where pedestrians wait without crossing.
    """

    DRIVABLE = "drivable"  # only where the polygon lies on the drivable area (the road surface)
    POLYGON = "polygon"  # the whole polygon, kerb ends included


@dataclass(frozen=True)
class LabelConfig:
    """Parameters of the derived-label rule (defaults: the simulator's benchmark definition).

    Attributes:
        front_view_half_angle_deg: Half opening of the ego's front-view sector, deg.
        front_view_range_m: Radius of the front-view sector, m.
        path_ahead_min_m: Nearest arc length ahead of the ego's front bumper that counts, m.
        path_ahead_max_m: Farthest arc length ahead of the ego's front bumper that counts, m.
        corridor_half_width_m: Half width of the ego's path corridor: half a 3.5 m lane plus
            0.75 m for the ego's own lateral wander and box noise, m.
        path_resample_m: Spacing of path samples used to find crosswalks on the path, m.
        extend_path_straight: Continue a path shorter than ``path_ahead_max_m`` straight ahead.
        crosswalk_extent: Which part of a crosswalk counts as the carriageway.
    """

    front_view_half_angle_deg: float = 60.0
    front_view_range_m: float = 50.0
    path_ahead_min_m: float = 0.0
    path_ahead_max_m: float = 50.0
    corridor_half_width_m: float = 2.5
    path_resample_m: float = 0.5
    extend_path_straight: bool = True
    crosswalk_extent: CrosswalkExtent = CrosswalkExtent.DRIVABLE

    def __post_init__(self) -> None:
        if not 0.0 < self.front_view_half_angle_deg <= 180.0 or self.front_view_range_m <= 0.0:
            raise GraphsimInputError(f"invalid front view in {self}")
        if not 0.0 <= self.path_ahead_min_m < self.path_ahead_max_m:
            raise GraphsimInputError(f"invalid path range in {self}")
        if self.corridor_half_width_m <= 0.0 or self.path_resample_m <= 0.0:
            raise GraphsimInputError(f"corridor width and resample spacing must be positive in {self}")


def project_onto_polyline(xy_m: np.ndarray, line_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest point of a polyline.

    Args:
        xy_m: (N, 2) points, m.
        line_m: (S + 1, 2) polyline, S >= 1, m.

    Returns:
        dist_m: (N,) distance to the polyline, m.
        arc_m: (N,) arc length of the nearest point from the polyline's start, m.
    """
    a, b = line_m[:-1], line_m[1:]
    d = b - a
    seg_len = np.linalg.norm(d, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    rel = xy_m[:, None, :] - a[None, :, :]
    len2 = np.where(seg_len > 0, seg_len**2, 1.0)
    t = np.clip(np.einsum("nsk,sk->ns", rel, d) / len2[None, :], 0.0, 1.0)
    diff = rel - t[..., None] * d[None, :, :]
    dist = np.linalg.norm(diff, axis=2)
    best = np.argmin(dist, axis=1)
    rows = np.arange(xy_m.shape[0])
    return dist[rows, best], cum[best] + t[rows, best] * seg_len[best]


def ego_path(ego_xy_m: np.ndarray, ego_yaw_rad: np.ndarray, frame: int, length_m: float, extend: bool) -> np.ndarray:
    """The ego's path from frame ``frame``: its future positions, cut at ``length_m`` of arc length.

    Args:
        ego_xy_m: (F, 2) ego positions, m.
        ego_yaw_rad: (F,) ego headings, rad.
        frame: Current frame index.
        length_m: Arc length to keep, m.
        extend: Continue a shorter path straight along the ego's last heading up to ``length_m``.

    Returns:
        (S + 1, 2) polyline starting at the ego's current position; a single point when the
        ego never moves again and ``extend`` is off.
    """
    pts = ego_xy_m[frame:]
    step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    pts = pts[np.concatenate([[True], step > 1e-6])]
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    if cum[-1] > length_m:
        cut = int(np.searchsorted(cum, length_m))
        frac = (length_m - cum[cut - 1]) / (cum[cut] - cum[cut - 1])
        return np.vstack([pts[:cut], pts[cut - 1] + frac * (pts[cut] - pts[cut - 1])])
    if extend and cum[-1] < length_m:
        yaw = ego_yaw_rad[-1]
        return np.vstack([pts, pts[-1] + (length_m - cum[-1]) * np.array([np.cos(yaw), np.sin(yaw)])])
    return pts


def _resample(line_m: np.ndarray, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``spacing_m`` along a polyline and their arc lengths."""
    seg = np.linalg.norm(np.diff(line_m, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    arcs = np.arange(0.0, cum[-1] + 1e-9, spacing_m)
    return np.column_stack([np.interp(arcs, cum, line_m[:, 0]), np.interp(arcs, cum, line_m[:, 1])]), arcs


def in_front_view(
    ego_xy_m: np.ndarray, ego_yaw_rad: float, xy_m: np.ndarray, half_angle_deg: float, range_m: float
) -> np.ndarray:
    """Points inside the ego's front-view sector (the simulator's labels use this too).

    Args:
        ego_xy_m: (2,) ego box centre, m.
        ego_yaw_rad: Ego heading, rad.
        xy_m: (N, 2) points, m.
        half_angle_deg: Half opening of the sector around the heading, deg.
        range_m: Sector radius from the ego's box centre, m.

    Returns:
        (N,) bool.
    """
    d = np.asarray(xy_m, dtype=np.float64) - ego_xy_m
    dist = np.hypot(d[:, 0], d[:, 1])
    bearing = np.arctan2(d[:, 1], d[:, 0]) - ego_yaw_rad
    bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
    return (dist <= range_m) & (np.abs(bearing) <= np.radians(half_angle_deg))


def _crossing_end(on_road: np.ndarray, present: np.ndarray, start: int) -> int:
    """Last frame of the stay on the carriageway that begins at ``start`` (frames where absent are skipped)."""
    seen = np.flatnonzero(present[start:]) + start
    off = np.flatnonzero(~on_road[seen])
    return int(seen[off[0] - 1]) if off.size else int(seen[on_road[seen]][-1])


def _on_path(
    pts: np.ndarray,
    path: np.ndarray,
    drivable: np.ndarray,
    in_cw: np.ndarray,
    lanes: LaneIndex,
    config: LabelConfig,
    arc_min: float,
    arc_max: float,
) -> np.ndarray:
    """(N,) bool: the (N, 2) points ``pts`` (m) lie on the ego's (K, 2) ``path`` between ``arc_min``
    and ``arc_max`` m of arc, on drivable ground within the corridor or on a crosswalk the path
    crosses there (``drivable``: (N,) bool, ``in_cw``: (N, C) bool per crosswalk)."""
    on_path = np.zeros(pts.shape[0], dtype=bool)
    if path.shape[0] >= 2:
        dist, arc = project_onto_polyline(pts, path)
        on_path = drivable & (dist <= config.corridor_half_width_m) & (arc >= arc_min) & (arc <= arc_max)
        if in_cw.any():
            samples, arcs = _resample(path, config.path_resample_m)
            ahead = (arcs >= arc_min) & (arcs <= arc_max)
            crosswalk_on_path = lanes.crosswalks.mask(samples[ahead]).any(axis=0)
            on_path |= (in_cw & crosswalk_on_path[None, :]).any(axis=1)
    return on_path


def _label_of(
    track_id: str,
    timestamps_ns: np.ndarray,
    front: np.ndarray,
    crossing: np.ndarray,
    on_road: np.ndarray,
    present: np.ndarray,
) -> pb.PedestrianLabel | None:
    """One pedestrian's ``derived`` label from its (F,) bool per-frame masks; None if never in front view."""
    fv_frames = np.flatnonzero(front)
    if not fv_frames.size:
        return None
    label = pb.PedestrianLabel(
        track_id=track_id,
        front_view_start_ns=int(timestamps_ns[fv_frames[0]]),
        front_view_end_ns=int(timestamps_ns[fv_frames[-1]]),
        derived=True,
    )
    cross_frames = np.flatnonzero(crossing)
    if cross_frames.size:
        start = int(cross_frames[0])
        label.crossing = True
        label.crossing_start_ns = int(timestamps_ns[start])
        label.crossing_end_ns = int(timestamps_ns[_crossing_end(on_road, present, start)])
    return label


def derive_labels(
    timestamps_ns: np.ndarray,
    ego_xy_m: np.ndarray,
    ego_yaw_rad: np.ndarray,
    ego_length_m: float,
    ped_ids: Sequence[str],
    ped_present: np.ndarray,
    ped_xy_m: np.ndarray,
    lanes: LaneIndex,
    config: LabelConfig | None = None,
) -> list[pb.PedestrianLabel]:
    """Derive the crossing labels of a log's pedestrians from geometry (see the module docstring).

    Args:
        timestamps_ns: (F,) int64 frame times, ns.
        ego_xy_m: (F, 2) ego box centres, m.
        ego_yaw_rad: (F,) ego headings, rad.
        ego_length_m: Ego box length (its front bumper is half of it ahead of the centre), m.
        ped_ids: (P,) pedestrian track ids.
        ped_present: (P, F) bool, pedestrian observed in frame f.
        ped_xy_m: (P, F, 2) pedestrian positions, m (ignored where absent).
        lanes: The map's index (drivable areas, crosswalks, lane footprints).
        config: Rule parameters.

    Returns:
        One ``derived`` label per pedestrian that enters the front view, in ``ped_ids`` order.
    """
    config = config or LabelConfig()
    num_p, num_f = ped_present.shape
    if ped_xy_m.shape != (num_p, num_f, 2) or len(ped_ids) != num_p or timestamps_ns.shape != (num_f,):
        raise GraphsimInputError("pedestrian arrays disagree with (P, F)")
    bumper_m = 0.5 * ego_length_m
    arc_min, arc_max = bumper_m + config.path_ahead_min_m, bumper_m + config.path_ahead_max_m
    on_road = np.zeros((num_p, num_f), dtype=bool)
    p_idx, f_idx = np.nonzero(ped_present)
    points = ped_xy_m[p_idx, f_idx]
    drivable = lanes.is_drivable(points)
    in_cw = lanes.crosswalks.mask(points)
    if config.crosswalk_extent is CrosswalkExtent.DRIVABLE:
        in_cw &= drivable[:, None]
    on_road[p_idx, f_idx] = drivable | in_cw.any(axis=1)
    front = np.zeros((num_p, num_f), dtype=bool)
    crossing = np.zeros((num_p, num_f), dtype=bool)
    for f in np.unique(f_idx):
        sel = np.flatnonzero(f_idx == f)
        pts = points[sel]
        fv = in_front_view(
            ego_xy_m[f], float(ego_yaw_rad[f]), pts, config.front_view_half_angle_deg, config.front_view_range_m
        )
        # one corridor half-width past the far end, so points beyond it project past arc_max
        # instead of onto the path's end point
        path = ego_path(
            ego_xy_m, ego_yaw_rad, int(f), arc_max + config.corridor_half_width_m, config.extend_path_straight
        )
        on_path = _on_path(pts, path, drivable[sel], in_cw[sel], lanes, config, arc_min, arc_max)
        front[p_idx[sel], f] = fv
        crossing[p_idx[sel], f] = fv & on_path
    return [
        label
        for p, track_id in enumerate(ped_ids)
        if (label := _label_of(track_id, timestamps_ns, front[p], crossing[p], on_road[p], ped_present[p])) is not None
    ]
