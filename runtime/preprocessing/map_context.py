"""Map context of the target pedestrian (``TargetMapContext.KERB_CROSSWALK``, beyond the paper).

Three values per target and frame, appended after the node layout's columns of node 0 (every
other node holds 0 there):

* kerb: ``min(d_kerb, d_thresh_m) / d_thresh_m``, ``d_kerb`` the distance to the drivable area's
  outline (``LaneIndex.kerb_distance_m``), on either side of it;
* crosswalk: ``min(d_cross, d_thresh_m) / d_thresh_m``, 0 inside a crosswalk
  (``LaneIndex.crosswalk_distance_m``);
* on road: 1 if the target stands on the drivable area (``LaneIndex.is_drivable``), else 0.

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
