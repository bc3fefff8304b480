"""Relative importance B (paper Section III-E): how much an object matters to a target
pedestrian, from its signed distance along the pedestrian's nearest lane in the direction of
traffic (successor and predecessor lanes followed), ``off_road_importance`` off the drivable area.
"""

from __future__ import annotations

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.lanes import LaneIndex
from graphsim.runtime.preprocessing.config import ImportanceSign, PreprocessConfig
from graphsim.runtime.preprocessing.tracks import Window


def importance_from_along_lane(d_m: np.ndarray, config: PreprocessConfig) -> np.ndarray:
    """B[0, i] from the along-lane distance, d > 0 for approaching objects (Section III-E).

    ``ImportanceSign.PAPER`` is the literal formula; ``FLIPPED`` negates d (method.md item 7).
    """
    d = config.d_thresh_m
    signed = d_m if config.importance_sign is ImportanceSign.PAPER else -d_m
    out = signed.clip(-d, d)  # the method: np.clip's Python wrapper costs more than the clip
    out += d
    out /= 2 * d
    return out


def target_importance(
    lanes: LaneIndex,
    window: Window,
    tgt: np.ndarray,
    safe: np.ndarray,
    flat: np.ndarray,
    dist: np.ndarray,
    config: PreprocessConfig,
) -> np.ndarray:
    """(P, T, N) B[0, i]: along-lane importance on the target's nearest lane (method.md item 8).

    ``flat`` (P, T, N) indexes the flattened (T, U) arrays, node 0 being the target; ``dist``
    (P, T, N) is the distance to the target, m. B matters only where D < 1 (A = (1 - B) ⊙ (1 - D)
    is 0 from ``d_thresh_m`` on), so farther objects are not projected and get
    ``off_road_importance``.

    Only objects on the drivable area are projected (the others get ``off_road_importance``),
    and each (frame, reference lane, object) triple once, however many targets share it; each
    target is projected onto its own lane once per frame.

    Raises:
        GraphsimInputError: ``window.xy_m`` holds a non-finite coordinate.
    """
    cfg = config
    t_frames, u = window.present.shape
    p, n = safe.shape
    d = cfg.d_thresh_m
    # (2, T * U) x and y planes: the lane queries work on (M, 2) views of gathered columns, whose x
    # and y are then contiguous; checked once here, so that the queries skip their checks (check=False)
    planes_m = window.xy_m.reshape(-1, 2).T.copy()
    if not np.isfinite(planes_m).all():
        raise GraphsimInputError("window field 'xy_m' contains non-finite coordinates")
    # per (target, frame) row p * T + t, the order of flat's first two axes: no transposes below
    target_flat = (tgt[:, None] + np.arange(0, t_frames * u, u)).ravel()
    # each target's lane and its own arc length on it (the reference projection, reach 0)
    target_xy = planes_m.take(target_flat, axis=1).T
    lane, s_tgt = lanes.nearest_lane_and_arc_m(target_xy, cfg.lane_search_radius_m, check=False)
    on_road = window.present.reshape(-1) & lanes.is_drivable(planes_m.T, check=False)
    node_on_road = dist < d  # (P, T, N)
    node_on_road &= on_road.take(flat)
    has_lane = lane >= 0
    if not has_lane.all():  # rare: a target without a lane has no node to project
        node_on_road &= has_lane.reshape(p, t_frames, 1)
    node_on_road[..., 0] = False
    node = node_on_road.ravel().nonzero()[0]  # the nodes that get an along-lane importance
    out = np.empty((p, t_frames, n))
    out.fill(cfg.off_road_importance)
    if not node.size:  # nothing to project (small windows): skip the table building below
        return out
    node_pt = node // n  # their (target, frame) row
    # (reference lane, frame, object) triples, deduplicated through a dense (lanes in use, T, U)
    # table rather than np.unique: triple = slot << shift | flat, slots from 1 (0: no lane or
    # unused), the stride a power of two so that shifts and masks split the triples again
    shift = (t_frames * u - 1).bit_length()
    used = np.zeros(lanes.num_lanes + 1, dtype=bool)
    used[lane + 1] = True
    lanes_used = used.nonzero()[0] - 1
    offset_pt = (lanes_used.searchsorted(lane) + 1) << shift  # lanes_used is ascending
    triple = flat.take(node) | offset_pt.take(node_pt)
    needed = np.zeros((lanes_used.size + 1) << shift, dtype=bool)
    needed[triple] = True
    key = needed.nonzero()[0]
    s_by_triple = np.empty(needed.size)  # read only where written: at the triples
    # arc lengths from each reference lane's start of the objects on its corridor
    key_lane = lanes_used.take((key >> shift) - 1)
    key_xy = planes_m.take(key & ((1 << shift) - 1), axis=1).T
    s_by_triple[key] = lanes.corridor_arcs_m(key_lane, key_xy, d, check=False)
    # approaching (upstream of the target) is positive in the paper's convention; s_tgt - s_obj is
    # -(s_obj - s_tgt) exactly up to the sign of a zero, which the clip and + d cancel
    approaching_m = s_tgt.take(node_pt) - s_by_triple.take(triple)
    out.ravel()[node] = importance_from_along_lane(approaching_m, cfg)
    return out
