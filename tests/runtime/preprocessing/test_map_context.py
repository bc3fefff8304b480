"""Map context of the target (``TargetMapContext.KERB_CROSSWALK`` and ``KERB_CROSSWALK_EGO_PATH``): values
on hand-built maps, degenerate maps, rigid motions, the brute-force reference, and the preprocessor's node rows."""

import dataclasses
import math

import numpy as np
import pytest

from graphsim.runtime.io.mcap_log import TOPIC_MAP, iter_log
from graphsim.runtime.lanes import LaneIndex
from graphsim.runtime.lanes.boundaries import (
    OutlineDistance,
    outline_distance_reference_m,
    union_outline,
)
from graphsim.runtime.preprocessing.config import (
    DynamicsFrame,
    FeatureFrame,
    NodeFeatures,
    PreprocessConfig,
    TargetMapContext,
)
from graphsim.runtime.preprocessing.map_context import (
    EGO_PATH_REACH_M,
    ego_path_context,
    ego_path_context_reference,
    target_map_context,
    target_map_context_reference,
)
from graphsim.runtime.preprocessing.preprocessor import SECTION_COLUMNS, Preprocessor
from graphsim.runtime.preprocessing.rigid import RigidMotion, move_lane_map
from graphsim.runtime.preprocessing.tracks import frame_from_proto
from graphsim.runtime.proto import pb
from tests.golden.make_golden import DEMO_LOG
from tests.runtime.helpers import frame, obj

D = 20.0  # d_thresh_m


def _poly(pid, pts):
    return pb.Polygon(id=pid, points=[pb.Point2(x=float(x), y=float(y)) for x, y in pts])


def _lane(lid, pts, width=3.5):
    return pb.Lane(id=lid, centerline=[pb.Point2(x=float(x), y=float(y)) for x, y in pts], width=width)


def road_map(drivable=True, crosswalks=True) -> pb.LaneMap:
    """A 7 m wide east-west road y ∈ [-3.5, 3.5] from x = -50 to 20, drawn as two abutting polygons
    (a carriageway x ≤ 0 and a junction x ≥ 0, seam at x = 0), with a crosswalk x ∈ [-20, -16]."""
    lanes = [_lane("east", [(-50, -1.75), (20, -1.75)]), _lane("west", [(20, 1.75), (-50, 1.75)])]
    areas = [_poly("edge", [(-50, -3.5), (0, -3.5), (0, 3.5), (-50, 3.5)])]
    areas.append(_poly("junction", [(0, -3.5), (20, -3.5), (20, 3.5), (0, 3.5)]))
    cross = [_poly("zebra", [(-20, -3.5), (-16, -3.5), (-16, 3.5), (-20, 3.5)])]
    return pb.LaneMap(
        frame_id="map", lanes=lanes, drivable_areas=areas if drivable else [], crosswalks=cross if crosswalks else []
    )


CASES = {
    # name: (point, kerb m, crosswalk m, on road)
    "on the kerb's sidewalk side": ((-30.0, 5.5), 2.0, math.hypot(10.0, 2.0), 0.0),
    "on the road": ((-30.0, 0.5), 3.0, 10.0, 1.0),
    "at a crosswalk": ((-18.0, 0.0), 3.5, 0.0, 1.0),
    "beside the seam of two road polygons": ((0.5, 0.0), 3.5, 16.5, 1.0),
    "far from everything": ((-30.0, 40.0), 36.5, math.hypot(10.0, 36.5), 0.0),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_values_on_a_hand_built_map(name):
    (x, y), kerb_m, cross_m, on_road = CASES[name]
    got = target_map_context(LaneIndex.from_proto(road_map()), np.array([[[x, y]]]), D)
    expected = [min(kerb_m, D) / D, min(cross_m, D) / D, on_road]
    np.testing.assert_allclose(got[0, 0], expected, rtol=0, atol=1e-6)
    assert got.dtype == np.float32 and got.shape == (1, 1, 3)


def test_the_kerb_is_the_union_outline_not_the_seam():
    outline = union_outline(LaneIndex.from_proto(road_map()).drivable_areas)
    mid = outline.mean(axis=1)
    assert not np.any(np.isclose(mid[:, 0], 0.0) & (np.abs(mid[:, 1]) < 3.4)), "the seam at x = 0 is inside the road"
    total_m = np.hypot(*(outline[:, 1] - outline[:, 0]).T).sum()
    assert total_m == pytest.approx(2 * 70.0 + 2 * 7.0)  # the outline of the 70 x 7 m road


@pytest.mark.parametrize(
    ("drivable", "crosswalks", "expected"),
    [
        # no drivable-area polygons: kerb unknown (1); on road from the lane widths
        (False, True, [1.0, 10.0 / D, 1.0]),
        # no crosswalks: crosswalk value 1
        (True, False, [3.0 / D, 1.0, 1.0]),
        (False, False, [1.0, 1.0, 1.0]),
    ],
)
def test_degenerate_maps_give_the_documented_values(drivable, crosswalks, expected):
    lanes = LaneIndex.from_proto(road_map(drivable, crosswalks))
    got = target_map_context(lanes, np.array([[[-30.0, 0.5]]]), D)
    np.testing.assert_allclose(got[0, 0], expected, rtol=0, atol=1e-6)


def test_an_empty_map_gives_far_values_and_off_road():
    lanes = LaneIndex.from_proto(pb.LaneMap(frame_id="map"))
    got = target_map_context(lanes, np.array([[[0.0, 0.0], [5.0, 5.0]]]), D)
    np.testing.assert_array_equal(got[0], [[1, 1, 0], [1, 1, 0]])
    assert target_map_context(lanes, np.zeros((0, 5, 2)), D).shape == (0, 5, 3)


def _demo_map() -> pb.LaneMap:
    return next(r.message for r in iter_log(DEMO_LOG, [TOPIC_MAP]))


def _points_near_roads(lane_map: pb.LaneMap, count: int, seed: int) -> np.ndarray:
    """(count, 2) points within ~12 m of random centreline vertices of the map."""
    rng = np.random.default_rng(seed)
    verts = np.array([(p.x, p.y) for lane in lane_map.lanes for p in lane.centerline])
    return verts[rng.integers(0, len(verts), count)] + rng.uniform(-12, 12, (count, 2))


def test_the_grid_query_equals_the_brute_force_reference_on_a_real_map():
    lane_map = _demo_map()
    lanes = LaneIndex.from_proto(lane_map)
    assert lanes.drivable_areas.num_polygons > 10 and lanes.crosswalks.num_polygons > 2
    xy = _points_near_roads(lane_map, 120, seed=3).reshape(4, 30, 2)
    got = target_map_context(lanes, xy, D)
    want = target_map_context_reference(lanes, xy, D)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
    # every kind of point occurs: on and off the road, inside a crosswalk, near and beyond the clip
    assert 0 < got[..., 2].mean() < 1
    assert (got[..., 1] == 0).any() and (got[..., 0] < 0.25).any()


def test_outline_distances_are_exact_within_the_radius_and_inf_beyond():
    rng = np.random.default_rng(0)
    segments = rng.uniform(-50, 50, (40, 2, 2))
    points = rng.uniform(-80, 80, (300, 2))
    ref = outline_distance_reference_m(points, segments)
    got = OutlineDistance(segments, radius_m=6.0).distance_m(points)
    near = ref <= 6.0
    assert 20 < near.sum() < 300
    np.testing.assert_allclose(got[near], ref[near], rtol=0, atol=1e-9)
    assert np.isinf(got[~near]).all()
    assert np.isinf(OutlineDistance(np.zeros((0, 2, 2)), 6.0).distance_m(points)).all()


def test_rigid_motions_change_no_value():
    lane_map = _demo_map()
    xy = _points_near_roads(lane_map, 80, seed=5)
    base = target_map_context(LaneIndex.from_proto(lane_map), xy[None], D)
    for motion in (
        RigidMotion(angle_rad=1.1, tx_m=3000.0, ty_m=-700.0),
        RigidMotion(angle_rad=4.0, tx_m=-5e3, ty_m=2e3),
    ):
        moved_map = LaneIndex.from_proto(move_lane_map(lane_map, motion))
        moved = target_map_context(moved_map, motion.points(xy)[None], D)
        # distances to ~1e-9 m after moving a km-scale world; flags exact away from the outlines
        np.testing.assert_allclose(moved, base, rtol=0, atol=1e-6)


def _frames(ped_xy):
    ped = [obj("p", pb.PEDESTRIAN, x, y) for x, y in ped_xy]
    car = obj("car", pb.VEHICLE, -40.0, -1.75)
    return [frame_from_proto(frame(t * 100_000_000, (-45.0, -1.75), [ped[t], car])) for t in range(5)]


@pytest.mark.parametrize("layout", list(NodeFeatures), ids=lambda v: v.value)
def test_the_preprocessor_appends_the_context_to_the_target_node_only(layout):
    base = PreprocessConfig(
        dynamics_frame=DynamicsFrame.TARGET_RELATIVE, feature_frame=FeatureFrame.EGO_HEADING, node_features=layout
    )
    on = dataclasses.replace(base, target_map_context=TargetMapContext.KERB_CROSSWALK)
    assert on.num_node_features == base.num_node_features + 3
    path = [(-30.0, 5.5), (-30.0, 4.5), (-30.0, 3.0), (-30.0, 1.0), (-30.0, 0.5)]  # stepping onto the road
    frames = _frames(path)
    without = Preprocessor(road_map(), base).prepare_frames(frames)
    with_map = Preprocessor(road_map(), on).prepare_frames(frames)
    q = base.num_node_features
    assert with_map.nodes.shape == (*without.nodes.shape[:-1], q + 3)
    np.testing.assert_array_equal(with_map.nodes[..., :q], without.nodes)
    np.testing.assert_array_equal(with_map.nodes[:, :, 1:, q:], 0.0)
    kerb = [2.0, 1.0, 0.5, 2.5, 3.0]
    expected = [
        [k / D, math.hypot(10.0, max(y - 3.5, 0.0)) / D, float(y <= 3.5)] for k, (_, y) in zip(kerb, path, strict=True)
    ]
    np.testing.assert_allclose(with_map.nodes[0, :, 0, q:], expected, rtol=0, atol=1e-6)
    for name in ("adjacency", "ped_dynamics", "ego_dynamics", "node_mask"):
        np.testing.assert_array_equal(getattr(with_map, name), getattr(without, name))
    assert q == (SECTION_COLUMNS if layout is NodeFeatures.GRAPHSIM else 2)


def test_the_default_is_none_and_left_out_of_stored_configs():
    cfg = PreprocessConfig()
    assert cfg.target_map_context is TargetMapContext.NONE and cfg.num_node_features == 35
    assert "target_map_context" not in cfg.to_stable_dict()
    on = dataclasses.replace(cfg, target_map_context=TargetMapContext.KERB_CROSSWALK)
    assert on.to_stable_dict()["target_map_context"] == "kerb_crosswalk"


@pytest.mark.parametrize("half_width_m", [1.0, 30.0], ids=["narrow", "wider-than-the-radius"])
def test_points_deep_inside_a_crosswalk_read_zero(half_width_m):
    # the containment test is skipped for points farther from every crosswalk edge than any crosswalk's
    # half width; deep inside a square wider than twice the radius the edges are beyond it (inf)
    w = half_width_m
    square = _poly("plaza", [(-w, -w), (w, -w), (w, w), (-w, w)])
    bent = _poly("bent", [(100, 0), (140, 0), (140, 2), (102, 2), (102, 40), (100, 40)])  # an L, 2 m wide
    lanes = LaneIndex.from_proto(pb.LaneMap(frame_id="map", crosswalks=[square, bent]))
    xy = np.array([[[0.0, 0.0], [0.3 * w, -0.2 * w], [101.0, 30.0], [120.0, 1.0], [110.0, 20.0], [w + 0.5, 0.0]]])
    got = target_map_context(lanes, xy, D)
    np.testing.assert_allclose(got, target_map_context_reference(lanes, xy, D), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(got[0, :4, 1], 0.0)
    assert got[0, 4, 1] == pytest.approx(8.0 / D) and got[0, 5, 1] == pytest.approx(0.5 / D)


def test_ego_path_values_on_a_hand_built_road():
    # the ego drives east on the lane y = -1.75 (x from -50 to 20), at x = -45
    lanes = LaneIndex.from_proto(road_map())
    ego = np.tile([-45.0, -1.75], (4, 1))
    xy = np.array([[[-30.0, 5.5], [-30.0, 0.5], [-60.0, -1.75], [10.0, -1.75]]])
    got = ego_path_context(lanes, ego, xy, D, search_radius_m=30.0)
    want = [
        [7.25 / D, 15.0 / EGO_PATH_REACH_M],  # on the sidewalk beside the lane, 15 m ahead
        [2.25 / D, 15.0 / EGO_PATH_REACH_M],  # on the other lane
        [10.0 / D, -5.0 / EGO_PATH_REACH_M],  # beyond the lane's start, behind the ego
        [0.0, 55.0 / EGO_PATH_REACH_M],  # on the lane 55 m ahead: the arc clips at the reach
    ]
    np.testing.assert_allclose(got[0], np.minimum(want, [1.0, 1.0]), rtol=0, atol=1e-6)
    far_ego = np.tile([-45.0, 100.0], (4, 1))  # no lane within the search radius
    np.testing.assert_array_equal(ego_path_context(lanes, far_ego, xy, D, 30.0)[0], [[1.0, 0.0]] * 4)
    assert ego_path_context(lanes, ego, np.zeros((0, 4, 2)), D, 30.0).shape == (0, 4, 2)


def test_ego_path_equals_its_pair_by_pair_reference_on_a_real_map_and_ignores_rigid_motions():
    lane_map = _demo_map()
    lanes = LaneIndex.from_proto(lane_map)
    ego = _points_near_roads(lane_map, 30, seed=4) * 0.98  # some egos far from any lane
    xy = _points_near_roads(lane_map, 120, seed=3).reshape(4, 30, 2)
    got = ego_path_context(lanes, ego, xy, D, 10.0)
    np.testing.assert_array_equal(got, ego_path_context_reference(lanes, ego, xy, D, 10.0))
    assert 0 < (got[..., 0] < 1).mean() < 1 and (got[..., 1] > 0).any() and (got[..., 1] < 0).any()
    motion = RigidMotion(angle_rad=2.2, tx_m=-900.0, ty_m=400.0)
    moved = LaneIndex.from_proto(move_lane_map(lane_map, motion))
    moved_got = ego_path_context(moved, motion.points(ego), motion.points(xy.reshape(-1, 2)).reshape(xy.shape), D, 10.0)
    np.testing.assert_allclose(moved_got, got, rtol=0, atol=1e-6)


def test_the_preprocessor_appends_the_ego_path_after_the_kerb_and_crosswalk():
    base = PreprocessConfig(
        dynamics_frame=DynamicsFrame.TARGET_RELATIVE,
        feature_frame=FeatureFrame.EGO_HEADING,
        target_map_context=TargetMapContext.KERB_CROSSWALK,
    )
    on = dataclasses.replace(base, target_map_context=TargetMapContext.KERB_CROSSWALK_EGO_PATH)
    assert on.num_node_features == base.num_node_features + 2
    assert on.to_stable_dict()["target_map_context"] == "kerb_crosswalk_ego_path"
    path = [(-30.0, 5.5), (-30.0, 4.5), (-30.0, 3.0), (-30.0, 1.0), (-30.0, 0.5)]
    frames = _frames(path)
    kerb = Preprocessor(road_map(), base).prepare_frames(frames)
    with_path = Preprocessor(road_map(), on).prepare_frames(frames)
    q = base.num_node_features
    np.testing.assert_array_equal(with_path.nodes[..., :q], kerb.nodes)
    np.testing.assert_array_equal(with_path.nodes[:, :, 1:, q:], 0.0)
    # the ego stands at x = -45 on the eastbound lane y = -1.75 in every frame
    expected = [[(y + 1.75) / D, 15.0 / EGO_PATH_REACH_M] for _, y in path]
    np.testing.assert_allclose(with_path.nodes[0, :, 0, q:], expected, rtol=0, atol=1e-6)
