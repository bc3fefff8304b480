import numpy as np

from graphsim.runtime.lanes import LaneIndex
from graphsim.runtime.preprocessing.tracks import Category, frame_from_proto
from graphsim.tools.bench.scenes import GridSpec, grid_lane_map, synthetic_scene


def test_grid_lane_map_is_a_valid_connected_map():
    spec = GridSpec(intersections=3)
    lane_map = grid_lane_map(spec)
    index = LaneIndex.from_proto(lane_map)
    # 2 axes × 3 roads × 2 directions × 4 segments
    assert index.num_lanes == 48
    assert len(lane_map.crosswalks) == 9 * 4
    ids = {lane.id for lane in lane_map.lanes}
    for lane in lane_map.lanes:
        assert set(lane.successors) <= ids and set(lane.predecessors) <= ids
    # Right-hand traffic: the lane south of the x road's centreline runs +x.
    lane, _ = index.nearest_lane(np.array([[40.0, -1.75]]), 5.0)
    line = index.centerline(int(lane[0]))
    assert line[-1, 0] > line[0, 0]
    assert index.is_drivable(np.array([[40.0, 0.0], [40.0, 6.0]])).tolist() == [True, False]
    assert index.in_crosswalk(np.array([[0.0, 7.0]])).tolist() == [True]


def test_synthetic_scene_places_road_users_where_they_belong():
    lane_map = grid_lane_map()
    index = LaneIndex.from_proto(lane_map)
    frames = [frame_from_proto(m) for m in synthetic_scene(20, 100, 10, seed=1)]
    assert [f.num_objects for f in frames] == [101] * 10
    f = frames[0]
    ped = f.category == Category.PEDESTRIAN
    veh = f.category == Category.VEHICLE
    assert ped.sum() == 20 and (f.category == Category.BICYCLE).sum() == 8
    assert index.is_drivable(f.xy_m[veh]).all()  # ego and vehicles on the road
    assert not index.is_drivable(f.xy_m[ped]).any()  # pedestrians start on sidewalks
    near = np.linalg.norm(f.xy_m[1:] - f.xy_m[0], axis=1)
    assert np.median(near) < 40.0
    np.testing.assert_array_equal(np.diff([fr.timestamp_ns for fr in frames]), 100_000_000)


def test_synthetic_scene_is_deterministic_per_seed():
    a = synthetic_scene(3, 8, 5, seed=7)
    b = synthetic_scene(3, 8, 5, seed=7)
    c = synthetic_scene(3, 8, 5, seed=8)
    assert a == b and a != c
