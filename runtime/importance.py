"""Relative importance B (paper Section III-E): how much an object matters to a target
pedestrian, from its signed distance along the pedestrian's nearest lane in the direction of
traffic (successor and predecessor lanes followed), ``off_road_importance`` off the drivable area.
"""

from __future__ import annotations

import numpy as np

from graphsim.runtime.config import ImportanceSign, PreprocessConfig
from graphsim.runtime.lanes import LaneIndex
from graphsim.runtime.tracks import Window


def importance_from_along_lane(d_m: np.ndarray, config: PreprocessConfig) -> np.ndarray:
    """B[0, i] from the along-lane distance, d > 0 for approaching objects (Section III-E).

    ``ImportanceSign.PAPER`` is the literal formula; ``FLIPPED`` negates d (NOTES item 7).
    """
    d = config.d_thresh_m
    signed = d_m if config.importance_sign is ImportanceSign.PAPER else -d_m
    return (np.clip(signed, -d, d) + d) / (2 * d)


def target_importance(
    lanes: LaneIndex,
    window: Window,
    tgt: np.ndarray,
    safe: np.ndarray,
    flat: np.ndarray,
    dist: np.ndarray,
    config: PreprocessConfig,
) -> np.ndarray:
    """(P, T, N) B[0, i]: along-lane importance on the target's nearest lane (NOTES item 8).

    ``flat`` (P, T, N) indexes the flattened (T, U) arrays; ``dist`` (P, T, N) is the distance
    to the target, m. B matters only where D < 1 (A = (1 - B) ⊙ (1 - D) is 0 from
    ``d_thresh_m`` on), so farther objects are not projected and get ``off_road_importance``.

    Only objects on the drivable area are projected (the others get ``off_road_importance``),
    and each (frame, reference lane, object) triple once, however many targets share it; each
    target is projected onto its own lane once per frame.
    """
    cfg = config
    t_frames, u = window.present.shape
    p, n = safe.shape
    target_xy = np.take(window.xy_m, tgt, axis=1).reshape(-1, 2)  # (T * P, 2)
    lane, _ = lanes.nearest_lane(target_xy, cfg.lane_search_radius_m)
    on_lane = np.flatnonzero(lane >= 0)
    if on_lane.size == 0:
        return np.full((p, t_frames, n), cfg.off_road_importance)
    on_road = window.present & lanes.is_drivable(window.xy_m.reshape(-1, 2)).reshape(t_frames, u)
    node_on_road = np.take(on_road, flat)  # (P, T, N)
    node_on_road &= (lane >= 0).reshape(t_frames, p).T[:, :, None]
    node_on_road &= dist < cfg.d_thresh_m
    node_on_road[..., 0] = False
    # (frame, reference lane, object) triples, deduplicated through a dense (T, lanes in use, U)
    # table rather than np.unique; lane -1 (no lane) takes slot 0 and is never looked up.
    used = np.zeros(lanes.num_lanes + 1, dtype=bool)
    used[lane + 1] = True
    lanes_used = np.flatnonzero(used) - 1
    slots = lanes_used.size
    slot = (np.cumsum(used)[lane + 1] - 1).reshape(t_frames, p)
    frame_slot = np.arange(0, t_frames * slots, slots)[:, None] + slot
    triple = frame_slot.T[:, :, None] * u + safe[:, None, :]  # (P, T, N)
    needed = np.zeros(t_frames * slots * u, dtype=bool)
    needed[triple[node_on_road]] = True
    key = np.flatnonzero(needed)
    key_frame_slot, key_u = np.divmod(key, u)
    key_frame, key_slot = np.divmod(key_frame_slot, slots)
    # arc lengths from each reference lane's start: objects on its corridor, targets on the lane
    s_obj, s_on_lane = lanes.corridor_and_lane_arcs_m(
        lanes_used[key_slot],
        np.take(window.xy_m.reshape(-1, 2), key_frame * u + key_u, axis=0),  # flat: no 2-D fancy index
        lane[on_lane],
        target_xy[on_lane],
        cfg.d_thresh_m,
    )
    s_by_triple = np.zeros(needed.size)
    s_by_triple[key] = s_obj
    s_tgt = np.zeros(t_frames * p)
    s_tgt[on_lane] = s_on_lane
    downstream_m = np.take(s_by_triple, triple) - s_tgt.reshape(t_frames, p).T[:, :, None]
    # approaching (upstream of the target) is positive in the paper's convention
    return np.where(node_on_road, importance_from_along_lane(-downstream_m, cfg), cfg.off_road_importance)
