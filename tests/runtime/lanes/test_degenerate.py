"""Degenerate lane-map geometry is dropped and counted with one warning; non-finite coordinates still refuse."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.lanes import LaneIndex
from graphsim.runtime.lanes.degenerate import drop_degenerate, polygon_defect
from graphsim.runtime.proto import pb


def _pts(points):
    return [pb.Point2(x=x, y=y) for x, y in points]


def _map() -> pb.LaneMap:
    """Two good lanes, a one-point lane they reference, a zero-length (kept) lane, one good and three
    degenerate polygons."""
    m = pb.LaneMap(frame_id="map")
    m.lanes.add(id="a", centerline=_pts([(0, 0), (10, 0)]), width=3.0, successors=["stub", "b"])
    m.lanes.add(id="stub", centerline=_pts([(10, 0)]), width=3.0, predecessors=["a"])
    m.lanes.add(id="b", centerline=_pts([(10, 0), (20, 0)]), width=3.0, predecessors=["a", "stub"])
    m.lanes.add(id="dot", centerline=_pts([(30, 0), (30, 0)]), width=3.0)
    m.drivable_areas.add(id="edge:a", points=_pts([(0, -2), (20, -2), (20, 2), (0, 2)]))
    m.drivable_areas.add(id="junction:114-end", points=_pts([(20, -2), (20, 2)]))  # a SUMO dead end
    m.drivable_areas.add(id="flat", points=_pts([(0, 5), (5, 5), (10, 5)]))  # collinear: zero area
    m.crosswalks.add(id="dup", points=_pts([(1, 1), (1, 1), (2, 2), (1, 1)]))  # 2 distinct points
    return m


def test_degenerate_elements_are_dropped_with_one_warning_and_counted():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        idx = LaneIndex.from_proto(_map())
    messages = [str(w.message) for w in caught]
    assert len(messages) == 1, messages
    assert "dropped 4 degenerate element(s) (1 lanes, 2 drivable areas, 1 crosswalks)" in messages[0]
    assert "lane 'stub'" in messages[0]
    assert idx.dropped_geometry.as_counts() == {"lanes": 1, "drivable_areas": 2, "crosswalks": 1}
    assert idx.lane_ids == ("a", "b", "dot")
    # references to the dropped lane are gone, the others still link a -> b (not dangling)
    assert idx.successors[0] == (1,) and idx.dangling_references == ()
    assert idx.drivable_areas.ids == ("edge:a",) and idx.crosswalks.num_polygons == 0
    np.testing.assert_array_equal(idx.is_drivable(np.array([[5.0, 0.0], [5.0, 5.0]])), [True, False])


def test_a_clean_map_is_not_copied_and_does_not_warn():
    m = pb.LaneMap()
    m.lanes.add(id="a", centerline=_pts([(0, 0), (10, 0)]), width=3.0)
    out, dropped = drop_degenerate(m)
    assert out is m and dropped.total == 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        LaneIndex.from_proto(m)


@pytest.mark.parametrize("where", ["lane", "polygon"])
def test_a_non_finite_coordinate_still_refuses_the_map_naming_the_field(where):
    m = _map()
    if where == "lane":
        m.lanes[2].centerline[1].x = math.nan
        match = r"lane 'b' \(lanes\[2\]\) field 'centerline'\[1\] has non-finite"
    else:
        m.drivable_areas[1].points[0].y = math.inf  # non-finite beats degenerate
        match = r"lane_map.drivable_areas\[1\] \(id 'junction:114-end'\) field 'points'\[0\] has non-finite"
    with pytest.raises(GraphsimInputError, match=match):
        LaneIndex.from_proto(m)


def test_polygon_defects():
    assert polygon_defect(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]])) == "2 distinct points, needs >= 3"
    assert polygon_defect(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]])) == "zero area"
    assert polygon_defect(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])) is None
