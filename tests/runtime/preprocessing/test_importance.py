"""Relative importance B: the batched target_importance against a per-node loop over the public
LaneIndex queries (nearest_lane, is_drivable, along_lane_m), bit for bit."""

import dataclasses

import numpy as np
import pytest

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.lanes import LaneIndex
from graphsim.runtime.preprocessing.config import ImportanceSign, PreprocessConfig
from graphsim.runtime.preprocessing.importance import importance_from_along_lane, target_importance
from graphsim.runtime.preprocessing.tracks import Window
from graphsim.runtime.proto import pb

SPACING_M = 60.0


def _grid_map(nx: int = 3, ny: int = 3) -> pb.LaneMap:
    """Two-way streets on a grid (a lane each way, linked at the nodes), their road polygons, and
    one polygon-free corner where only lanes exist."""
    nodes = [(i * SPACING_M, j * SPACING_M) for i in range(nx) for j in range(ny)]
    lanes, roads = [], []
    for a in nodes:
        for b in nodes:
            if abs(a[0] - b[0]) + abs(a[1] - b[1]) != SPACING_M:
                continue
            ab = np.subtract(b, a) / SPACING_M
            off = np.array([ab[1], -ab[0]]) * 1.75
            pts = [np.add(a, off) + f * np.subtract(b, a) for f in (0.0, 0.4, 1.0)]
            succ = [f"{b}-{c}" for c in nodes if abs(b[0] - c[0]) + abs(b[1] - c[1]) == SPACING_M and c != a]
            lanes.append(
                pb.Lane(id=f"{a}-{b}", centerline=[pb.Point2(x=x, y=y) for x, y in pts], width=3.5, successors=succ)
            )
            if a < b:
                lo, hi = np.minimum(a, b) - 3.5, np.maximum(a, b) + 3.5
                ring = [(lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])]
                roads.append(pb.Polygon(id=f"road{len(roads)}", points=[pb.Point2(x=x, y=y) for x, y in ring]))
    return pb.LaneMap(frame_id="map", lanes=lanes, drivable_areas=roads)


def _case(rng: np.random.Generator, t_frames: int, u: int, p: int, n: int):
    """A window of objects scattered over the map (some on the roads, some exactly tied), with P
    targets and N nodes each: the inputs of target_importance as the preprocessor builds them."""
    xy = rng.uniform(-20.0, 2 * SPACING_M + 20.0, (t_frames, u, 2))
    on_road = rng.random((t_frames, u)) < 0.5
    xy[on_road, 1] = np.round(xy[on_road, 1] / SPACING_M) * SPACING_M + rng.uniform(-3.0, 3.0, on_road.sum())
    xy[:, 2] = xy[:, 1]  # an exact tie: two objects at one place
    xy[:, 3] = (SPACING_M + 1.75, SPACING_M)  # on a lane, at a junction
    present = rng.random((t_frames, u)) < 0.9
    present[:, 0] = True
    xy[~present] = 0.0
    window = Window(
        timestamps_ns=np.arange(t_frames, dtype=np.int64) * 100_000_000,
        track_ids=tuple(f"o{i}" for i in range(u)),
        category=np.ones(u, dtype=np.int8),
        present=present,
        xy_m=xy,
        yaw_rad=np.zeros((t_frames, u)),
        size_m=np.ones((t_frames, u, 2)),
    )
    tgt = rng.choice(np.arange(1, u), p, replace=False)
    others = np.stack([rng.choice(np.delete(np.arange(u), t), n - 1, replace=False) for t in tgt])
    safe = np.concatenate([tgt[:, None], others], axis=1)  # (P, N), node 0 = the target
    flat = np.arange(0, t_frames * u, u)[:, None] + safe[:, None, :]  # (P, T, N)
    node_xy = xy.reshape(-1, 2)[flat]
    dist = np.linalg.norm(node_xy - node_xy[:, :, :1], axis=-1)
    return window, tgt, safe, flat, dist


def _reference(lanes: LaneIndex, window: Window, tgt, safe, dist, cfg: PreprocessConfig) -> np.ndarray:
    """B[0, i] node by node: the target's nearest lane, the object's drivability and presence, its
    distance along the lane's corridor (method.md item 8)."""
    p, n = safe.shape
    out = np.full((p, window.present.shape[0], n), cfg.off_road_importance)
    for i in range(p):
        for t in range(window.present.shape[0]):
            target = window.xy_m[t, tgt[i]][None]
            lane, _ = lanes.nearest_lane(target, cfg.lane_search_radius_m)
            if lane[0] < 0:
                continue
            for k in range(1, n):
                obj = window.xy_m[t, safe[i, k]]
                if window.present[t, safe[i, k]] and dist[i, t, k] < cfg.d_thresh_m and lanes.is_drivable(obj[None])[0]:
                    along = lanes.along_lane_m(lane, target, obj[None, None], cfg.d_thresh_m)
                    out[i, t, k] = importance_from_along_lane(-along, cfg)[0, 0]
    return out


@pytest.mark.parametrize("sign", list(ImportanceSign))
@pytest.mark.parametrize(("t_frames", "u", "p", "n"), [(5, 40, 6, 12), (3, 12, 1, 4), (5, 60, 20, 30)])
def test_target_importance_equals_the_per_node_reference(sign, t_frames, u, p, n):
    cfg = dataclasses.replace(PreprocessConfig(), importance_sign=sign)
    lanes = LaneIndex.from_proto(_grid_map())
    rng = np.random.default_rng(t_frames * 1000 + u)
    window, tgt, safe, flat, dist = _case(rng, t_frames, u, p, n)
    got = target_importance(lanes, window, tgt, safe, flat, dist, cfg)
    want = _reference(lanes, window, tgt, safe, dist, cfg)
    assert got.shape == (p, t_frames, n) and got.dtype == np.float64
    np.testing.assert_array_equal(got, want)
    if p > 1:  # the larger cases exercise both branches
        assert (got != cfg.off_road_importance).any() and (got == cfg.off_road_importance).any()


def test_targets_without_a_lane_and_maps_without_drivable_areas():
    rng = np.random.default_rng(2)
    window, tgt, safe, flat, dist = _case(rng, 4, 30, 5, 10)
    cfg = PreprocessConfig()
    far = dataclasses.replace(window, xy_m=window.xy_m + 1e4)  # every target beyond lane_search_radius_m
    np.testing.assert_array_equal(
        target_importance(LaneIndex.from_proto(_grid_map()), far, tgt, safe, flat, dist, cfg),
        np.full(dist.shape, cfg.off_road_importance),
    )
    no_polygons = _grid_map()
    del no_polygons.drivable_areas[:]  # drivable area from the lane widths instead
    lanes = LaneIndex.from_proto(no_polygons)
    got = target_importance(lanes, window, tgt, safe, flat, dist, cfg)
    np.testing.assert_array_equal(got, _reference(lanes, window, tgt, safe, dist, cfg))


def test_non_finite_positions_are_rejected():
    rng = np.random.default_rng(3)
    window, tgt, safe, flat, dist = _case(rng, 3, 12, 2, 4)
    xy = window.xy_m.copy()
    xy[1, 5] = (np.nan, 0.0)
    bad = dataclasses.replace(window, xy_m=xy)
    with pytest.raises(GraphsimInputError, match="xy_m"):
        target_importance(LaneIndex.from_proto(_grid_map()), bad, tgt, safe, flat, dist, PreprocessConfig())
