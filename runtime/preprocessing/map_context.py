"""Map context of the target pedestrian (``TargetMapContext.KERB_CROSSWALK``, beyond the paper).

Three values per target and frame, appended after the node layout's columns of node 0 (every
other node holds 0 there):

* kerb: ``min(d_kerb, d_thresh_m) / d_thresh_m``, ``d_kerb`` the distance to the drivable area's
  outline (``LaneIndex.kerb_distance_m``), on either side of it;
* crosswalk: ``min(d_cross, d_thresh_m) / d_thresh_m``, 0 inside a crosswalk
  (``LaneIndex.crosswalk_distance_m``);
* on road: 1 if the target stands on the drivable area (``LaneIndex.is_drivable``), else 0.

``KERB_CROSSWALK_EGO_PATH`` adds two more, where the target stands relative to the road ahead of
the ego (the benchmark labels a crossing on the ego's route 0–50 m ahead, ``graphsim.tools.sim.labels``;
in the ego's heading frame a straight offset says that only on straight roads):

* path distance: ``min(d_path, d_thresh_m) / d_thresh_m``, ``d_path`` the distance from the target to
  the corridor of the ego's nearest lane (``LaneIndex.project_to_corridor``, every successor branch
  to ``EGO_PATH_REACH_M`` beyond the lane's ends, and its predecessors);
* path arc: the arc length of that projection ahead of the ego's own projection onto its lane,
  ``clip(s_target - s_ego, -d_thresh_m, EGO_PATH_REACH_M) / EGO_PATH_REACH_M``.

An ego with no lane within ``lane_search_radius_m`` gives path distance 1 and arc 0. The ego's lane
is its nearest centreline, with no heading check: a vehicle drives on its own lane's centre, and a
nearest lane of the other direction or of a crossing junction connector only shifts the corridor by its
branches. Such a pick is rare: the nearest lane runs more than 45° off the ego's yaw in 0.17–0.33 % of the
default benchmark's ego frames and 1.1–1.3 % of the Berlin networks' (``docs/results/ego_lane_heading.py``).

Why node 0's row and not a separate input: the model's five named inputs (and every consumer of
them: export, the predictor, the stream) stay as they are, only Q grows by three, and the graph
convolution carries the context to the target's embedding like its other features.

Degenerate maps give documented values, never errors: without drivable-area polygons the kerb is
unknown and its value is 1 (as far as the clip allows; the on-road flag then comes from the lane
widths, ``is_drivable``'s fallback); without crosswalks the crosswalk value is 1. All three are
functions of distances and containment, so rigid motions of the world change none of them.
"""

from __future__ import annotations

import numpy as np

from graphsim.runtime.lanes import LaneIndex
from graphsim.runtime.lanes.boundaries import outline_distance_reference_m, polygon_edges, union_outline
from graphsim.runtime.preprocessing.config import MAP_CONTEXT_COLUMNS

# How far beyond the ends of the ego's lane its corridor reaches, m (the label's 50 m horizon).
EGO_PATH_REACH_M = 50.0


def target_map_context(lanes: LaneIndex, xy_m: np.ndarray, d_thresh_m: float) -> np.ndarray:
    """Map context of target positions.

    Args:
        lanes: The map.
        xy_m: (P, T, 2) finite target positions, m.
        d_thresh_m: The clip distance of eq. 7 (``PreprocessConfig.d_thresh_m``), m.

    Returns:
        (P, T, 3) float32 [kerb, crosswalk, on road] as the module docstring defines them.
    """
    shape = xy_m.shape[:-1]
    q = np.ascontiguousarray(xy_m, dtype=np.float64).reshape(-1, 2)
    out = np.empty((q.shape[0], MAP_CONTEXT_COLUMNS), dtype=np.float32)
    # inf (beyond the exact radius, or no outline) clips to 1
    out[:, 0] = np.minimum(lanes.kerb_distance_m(q, d_thresh_m, check=False), d_thresh_m) / d_thresh_m
    out[:, 1] = np.minimum(lanes.crosswalk_distance_m(q, d_thresh_m, check=False), d_thresh_m) / d_thresh_m
    out[:, 2] = lanes.is_drivable(q, check=False)
    return out.reshape(*shape, MAP_CONTEXT_COLUMNS)


def target_map_context_reference(lanes: LaneIndex, xy_m: np.ndarray, d_thresh_m: float) -> np.ndarray:
    """:func:`target_map_context` point by point by brute force (the readable version it is tested
    against): the same outline segments, every segment's distance, no grid."""
    kerb = union_outline(lanes.drivable_areas)
    crossings = polygon_edges(lanes.crosswalks.polygons)
    shape = xy_m.shape[:-1]
    q = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
    out = np.empty((q.shape[0], MAP_CONTEXT_COLUMNS), dtype=np.float32)
    for i, p in enumerate(q):
        point = p[None, :]
        d_kerb = outline_distance_reference_m(point, kerb)[0]
        inside_crosswalk = lanes.crosswalks.num_polygons > 0 and bool(lanes.in_crosswalk(point)[0])
        d_cross = 0.0 if inside_crosswalk else outline_distance_reference_m(point, crossings)[0]
        out[i, 0] = min(d_kerb, d_thresh_m) / d_thresh_m
        out[i, 1] = min(d_cross, d_thresh_m) / d_thresh_m
        out[i, 2] = float(lanes.is_drivable(point)[0])
    return out.reshape(*shape, MAP_CONTEXT_COLUMNS)


def ego_path_context(
    lanes: LaneIndex, ego_xy_m: np.ndarray, xy_m: np.ndarray, d_thresh_m: float, search_radius_m: float
) -> np.ndarray:
    """Where targets stand relative to the ego's lane corridor, per frame.

    Args:
        lanes: The map.
        ego_xy_m: (T, 2) finite ego positions, m.
        xy_m: (P, T, 2) finite target positions, m.
        d_thresh_m: The clip distance of eq. 7, m.
        search_radius_m: The ego's lane must lie within this, m (``lane_search_radius_m``).

    Returns:
        (P, T, 2) float32 [path distance, path arc] as the module docstring defines them.
    """
    p, t = xy_m.shape[:2]
    out = np.zeros((p, t, 2), dtype=np.float32)
    out[..., 0] = 1.0
    ego = np.ascontiguousarray(ego_xy_m, dtype=np.float64)
    lane, s_ego = lanes.nearest_lane_and_arc_m(ego, search_radius_m, check=False)
    frames = np.flatnonzero(lane >= 0)
    if p == 0 or frames.size == 0:
        return out
    # every (target, frame) pair with an ego lane, flat: one projection call
    q = np.ascontiguousarray(xy_m[:, frames], dtype=np.float64).reshape(-1, 1, 2)
    s_m, dist_m = lanes.project_to_corridor(np.tile(lane[frames], p), q, EGO_PATH_REACH_M)
    along_m = s_m[:, 0].reshape(p, -1) - s_ego[frames]
    out[:, frames, 0] = np.minimum(dist_m[:, 0].reshape(p, -1), d_thresh_m) / d_thresh_m
    out[:, frames, 1] = np.clip(along_m, -d_thresh_m, EGO_PATH_REACH_M) / EGO_PATH_REACH_M
    return out


def ego_path_context_reference(
    lanes: LaneIndex, ego_xy_m: np.ndarray, xy_m: np.ndarray, d_thresh_m: float, search_radius_m: float
) -> np.ndarray:
    """:func:`ego_path_context` pair by pair through the public lane queries (the readable version it
    is tested against): the ego's lane by :meth:`LaneIndex.nearest_lane`, the arc by
    :meth:`LaneIndex.along_lane_m`, the distance by :meth:`LaneIndex.project_to_corridor`."""
    p, t = xy_m.shape[:2]
    out = np.zeros((p, t, 2), dtype=np.float32)
    for k in range(t):
        ego = np.asarray(ego_xy_m[k], dtype=np.float64)[None]
        lane, _ = lanes.nearest_lane(ego, search_radius_m)
        for i in range(p):
            if lane[0] < 0:
                out[i, k] = (1.0, 0.0)
                continue
            target = np.asarray(xy_m[i, k], dtype=np.float64)[None, None]
            along = float(lanes.along_lane_m(lane, ego, target, EGO_PATH_REACH_M)[0, 0])
            dist = float(lanes.project_to_corridor(lane, target, EGO_PATH_REACH_M)[1][0, 0])
            out[i, k, 0] = min(dist, d_thresh_m) / d_thresh_m
            out[i, k, 1] = min(max(along, -d_thresh_m), EGO_PATH_REACH_M) / EGO_PATH_REACH_M
    return out
