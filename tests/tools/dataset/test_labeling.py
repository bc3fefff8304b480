import math

import numpy as np
import pytest

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.lanes import LaneIndex
from graphsim.runtime.proto import pb
from graphsim.tools.dataset.labeling import CrosswalkExtent, LabelConfig, derive_labels, ego_path, project_onto_polyline

F = 41  # 4 s at 10 Hz
TS = np.arange(F, dtype=np.int64) * 100_000_000 + 5_000


def _rect(x0, y0, x1, y1):
    return np.array([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], dtype=float)


def _map(drivable=(), crosswalks=(), lanes=()):
    lane_map = pb.LaneMap()
    for container, rects in ((lane_map.drivable_areas, drivable), (lane_map.crosswalks, crosswalks)):
        for i, rect in enumerate(rects):
            poly = container.add(id=str(i))
            for x, y in _rect(*rect):
                poly.points.add(x=x, y=y)
    for i, (line, width) in enumerate(lanes):
        lane = lane_map.lanes.add(id=f"l{i}", width=width)
        for x, y in line:
            lane.centerline.add(x=x, y=y)
    return LaneIndex.from_proto(lane_map)


ROAD = _map(drivable=[(-100, -5, 100, 5)])
EGO_XY = np.column_stack([10.0 * TS / 1e9, np.zeros(F)])  # 10 m/s along +x (box centre)
EGO_YAW = np.zeros(F)
EGO_LENGTH = 4.0  # the front bumper is 2 m ahead of the centre


def _label(ped_xy, lanes=ROAD, present=None, ego_xy=EGO_XY, ego_yaw=EGO_YAW, config=None):
    """The pedestrian's label, or None when it never enters the front view (no label, as in the simulator)."""
    ped_xy = np.asarray(ped_xy, dtype=float).reshape(1, F, 2)
    present = np.ones((1, F), dtype=bool) if present is None else present.reshape(1, F)
    labels = derive_labels(TS, ego_xy, ego_yaw, EGO_LENGTH, ["p"], present, ped_xy, lanes, config)
    assert len(labels) <= 1
    return labels[0] if labels else None


def _walk(x, y0, vy):
    return np.column_stack([np.full(F, x), y0 + vy * TS / 1e9])


def test_crossing_ahead_of_the_ego_is_positive():
    ped = _walk(30.0, -8.0, 4.0)  # y = -8 + 4 t
    label = _label(ped)
    assert label.crossing and label.derived
    # enters the 2.5 m corridor at y >= -2.5 (t >= 1.375 s -> frame 14); last on the road at y <= 5 (frame 32)
    assert label.crossing_start_ns == TS[14]
    assert label.crossing_end_ns == TS[32]
    # in view while y <= tan(60°) (30 - 10 t): last at t = 2.8 s (3.2 <= 3.46; at 2.9 s 3.6 > 1.73)
    assert label.front_view_start_ns == TS[0] and label.front_view_end_ns == TS[28]


def test_crossing_behind_the_ego_is_negative():
    assert _label(_walk(-10.0, -8.0, 4.0)) is None  # never in the front view: no label, no event
    # seen ahead first, but it reaches the corridor (y >= -2.5 at t = 2.75 s) after the ego has passed
    # x = 15 (at t = 1.3 s its bumper is there): in view, not crossing
    label = _label(_walk(15.0, -8.0, 2.0))
    assert label is not None and not label.crossing and label.front_view_start_ns == TS[0]


def test_on_the_path_but_outside_the_front_view_is_negative():
    # the ego turns left on a quarter circle of radius 10, then drives north along x = 10
    s = 10.0 * TS / 1e9
    quarter = math.pi * 5.0
    phi = np.minimum(s, quarter) / 10.0
    ego_xy = np.column_stack([10.0 * np.sin(phi), 10.0 * (1 - np.cos(phi)) + np.maximum(s - quarter, 0.0)])
    ego_yaw = phi
    lanes = _map(drivable=[(-100, -5, 15, 5), (5, -5, 15, 100)])
    present = np.zeros(F, dtype=bool)
    present[0] = True  # seen only while the ego heads east: bearing atan2(20, 10) = 63° > 60°
    ped = np.tile([10.0, 20.0], (F, 1))
    assert _label(ped, lanes, present, ego_xy, ego_yaw) is None
    wide = _label(ped, lanes, present, ego_xy, ego_yaw, LabelConfig(front_view_half_angle_deg=70.0))
    assert wide.crossing and wide.crossing_start_ns == TS[0]  # it is on the ego's future path


def test_on_the_road_beside_the_path_is_negative_unless_in_a_crosswalk_on_the_path():
    standing = np.tile([30.0, -4.0], (F, 1))  # on the drivable area, 4 m off the ego's path
    assert not _label(standing).crossing
    label = _label(standing, _map(drivable=[(-100, -5, 100, 5)], crosswalks=[(28, -5, 32, 5)]))
    # never leaves the carriageway: the stay ends at the last frame seen
    assert label.crossing and label.crossing_start_ns == TS[0] and label.crossing_end_ns == TS[-1]
    off_path_crosswalk = _map(drivable=[(-100, -5, 100, 5)], crosswalks=[(28, -5, 32, -3)])
    assert not _label(standing, off_path_crosswalk).crossing


def test_kerb_end_of_a_crosswalk_counts_only_with_the_polygon_extent():
    # the crosswalk reaches 2 m onto the pavement on both sides of the 10 m road
    lanes = _map(drivable=[(-100, -5, 100, 5)], crosswalks=[(28, -7, 32, 7)])
    waiting = np.tile([30.0, -6.0], (F, 1))  # at the kerb, inside the polygon, off the road
    label = _label(waiting, lanes)
    assert label is not None and not label.crossing
    assert _label(waiting, lanes, config=LabelConfig(crosswalk_extent=CrosswalkExtent.POLYGON)).crossing


def test_beyond_50_m_ahead_of_the_bumper_is_negative():
    far = _map(drivable=[(-100, -5, 200, 5)])
    wide_view = LabelConfig(front_view_range_m=100.0)  # so only the path range decides
    present = np.zeros(F, dtype=bool)
    present[0] = True  # ego centre at x = 0, bumper at 2: the path counts for x in [2, 52]
    assert not _label(_walk(53.0, -1.0, 0.0), far, present, config=wide_view).crossing
    assert _label(_walk(51.0, -1.0, 0.0), far, present, config=wide_view).crossing
    beside_hood = _label(_walk(1.5, -1.0, 0.0), far, present, config=wide_view)  # in view, behind the bumper
    assert beside_hood is not None and not beside_hood.crossing


def test_stopped_ego_path_continues_straight():
    ego_xy = np.zeros((F, 2))
    ped = _walk(20.0, -8.0, 4.0)
    assert _label(ped, ego_xy=ego_xy).crossing
    assert not _label(ped, ego_xy=ego_xy, config=LabelConfig(extend_path_straight=False)).crossing
    np.testing.assert_allclose(ego_path(ego_xy, EGO_YAW, 0, 52.0, True), [[0.0, 0.0], [52.0, 0.0]])
    np.testing.assert_allclose(
        ego_path(EGO_XY, EGO_YAW, 0, 2.5, True), [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.5, 0.0]], atol=1e-4
    )


def test_lane_footprints_stand_in_for_missing_drivable_areas():
    lanes = _map(lanes=[([(-100.0, 0.0), (100.0, 0.0)], 4.0)])
    label = _label(_walk(30.0, -8.0, 4.0), lanes)
    # on the 4 m lane footprint for |y| <= 2: start at y >= -2 (frame 15: y = -1.99998), last on it
    # at frame 24 (frame 25 is 5 µs past t = 2.5 s: y = 2.00002)
    assert label.crossing and (label.crossing_start_ns, label.crossing_end_ns) == (TS[15], TS[24])


def test_projection_onto_a_polyline():
    line = np.array([(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)])
    dist, arc = project_onto_polyline(np.array([(5.0, 1.0), (12.0, 4.0), (-3.0, 4.0)]), line)
    np.testing.assert_allclose(dist, [1.0, 2.0, 5.0])
    np.testing.assert_allclose(arc, [5.0, 14.0, 0.0])


def test_config_invariants():
    with pytest.raises(GraphsimInputError):
        LabelConfig(path_ahead_min_m=60.0)
    with pytest.raises(GraphsimInputError):
        LabelConfig(corridor_half_width_m=0.0)
