import math

import numpy as np
import pytest

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.tools.convert.nuscenes_map import MapConfig, arcline_points, lane_map_from_expansion, read_map_expansion

from . import nuscenes_fixture as fx


def _length(points):
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def test_lsr_arcline_matches_closed_form():
    r, a = 10.0, 7.0
    arc = {
        "start_pose": [1.0, 2.0, 0.0],
        "shape": "LSR",
        "radius": r,
        "segment_length": [math.pi * r / 2, a, math.pi * r / 2],
    }
    pts = arcline_points(arc, 0.5, "test")
    # quarter left, straight north, quarter right: ends heading east at (x0 + 2r, y0 + 2r + a)
    np.testing.assert_allclose(pts[0], [1.0, 2.0])
    np.testing.assert_allclose(pts[-1], [1.0 + 2 * r, 2.0 + 2 * r + a], atol=1e-9)
    # every point of the first arc lies on its circle (centre (x0, y0 + r))
    n_arc = math.ceil(math.pi * r / 2 / 0.5)
    first = pts[: n_arc + 1]
    np.testing.assert_allclose(np.hypot(first[:, 0] - 1.0, first[:, 1] - 12.0), r, atol=1e-9)
    # polyline length == the closed-form chord sum, and close to the arc length pi r + a
    chord = 2 * r * math.sin(math.pi * r / 2 / n_arc / (2 * r))
    assert _length(pts) == pytest.approx(2 * n_arc * chord + a, abs=1e-9)
    assert _length(pts) == pytest.approx(math.pi * r + a, rel=1e-3)
    assert np.linalg.norm(np.diff(pts, axis=0), axis=1).max() <= 0.5 + 1e-12


def test_right_turn_and_straight():
    pts = arcline_points(
        {"start_pose": [0, 0, math.pi / 2], "shape": "RSS", "radius": 5.0, "segment_length": [math.pi * 5.0, 3.0, 0.0]},
        0.25,
        "test",
    )
    # half circle to the right from heading north ends 2r east heading south, then 3 m south
    np.testing.assert_allclose(pts[-1], [10.0, -3.0], atol=1e-9)
    with pytest.raises(GraphsimInputError, match="L/S/R"):
        arcline_points({"start_pose": [0, 0, 0], "shape": "LX", "radius": 1.0, "segment_length": [1, 1, 1]}, 1.0, "f")


def test_lane_map_from_expansion(tmp_path):
    path = fx.write_map_expansion(tmp_path / "m.json")
    lane_map = lane_map_from_expansion(read_map_expansion(path), path, "test-town", MapConfig())
    lanes = {lane.id: lane for lane in lane_map.lanes}
    assert set(lanes) == {"lane-east", "lane-west", "conn-1"}
    east = np.array([(p.x, p.y) for p in lanes["lane-east"].centerline])
    assert _length(east) == pytest.approx(180.0)
    assert (np.diff(east[:, 0]) > 0).all()  # direction of traffic
    west = np.array([(p.x, p.y) for p in lanes["lane-west"].centerline])
    assert (np.diff(west[:, 0]) < 0).all()
    assert lanes["lane-east"].width == pytest.approx(fx.LANE_WIDTH)  # polygon area / length
    assert lanes["conn-1"].width == pytest.approx(MapConfig().default_lane_width_m)  # no polygon
    conn = np.array([(p.x, p.y) for p in lanes["conn-1"].centerline])
    np.testing.assert_allclose(conn[-1], [130.0, 10.0], atol=1e-9)
    # successors from connectivity; references outside the map ("lane-far") are dropped
    assert list(lanes["lane-east"].successors) == ["conn-1"]
    assert list(lanes["conn-1"].predecessors) == ["lane-east"]
    assert list(lanes["conn-1"].successors) == []
    assert len(lane_map.drivable_areas) == 1 and len(lane_map.crosswalks) == 1
    assert len(lane_map.crosswalks[0].points) == 4
    # cropping keeps only what is near the box
    cropped = lane_map_from_expansion(read_map_expansion(path), path, "t", MapConfig(), (-50.0, -5.0, 50.0, 5.0))
    assert {lane.id for lane in cropped.lanes} == {"lane-east", "lane-west"}
    assert list(cropped.lanes[0].successors) == []


def test_unreadable_map(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(GraphsimInputError, match="unreadable map expansion"):
        read_map_expansion(bad)
    bad.write_text('{"node": []}')
    with pytest.raises(GraphsimInputError, match="missing layer"):
        read_map_expansion(bad)
