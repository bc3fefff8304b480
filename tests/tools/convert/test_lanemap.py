import numpy as np

from graphsim.runtime.proto import pb
from graphsim.tools.convert.lanemap import add_lane, add_polygon


def test_lanes_and_polygons_are_appended_in_order_with_their_points_and_links():
    m = pb.LaneMap(frame_id="city")
    add_lane(m, "a", np.array([[0.0, 0.0], [10.0, 0.5]]), 3.5, ["b"], [])
    add_lane(m, "b", np.array([[10.0, 0.5], [20.0, 1.0], [30.0, 1.0]]), 3.0, (), iter(["a"]))
    add_polygon(m.crosswalks, "c", np.array([[1, 2], [3, 4], [5, 6]], dtype=np.int64))
    add_polygon(m.drivable_areas, "d:0", np.zeros((0, 2)))
    assert [(lane.id, lane.width, list(lane.successors), list(lane.predecessors)) for lane in m.lanes] == [
        ("a", 3.5, ["b"], []),
        ("b", 3.0, [], ["a"]),
    ]
    assert [(p.x, p.y) for p in m.lanes[1].centerline] == [(10.0, 0.5), (20.0, 1.0), (30.0, 1.0)]
    assert [(p.x, p.y) for p in m.crosswalks[0].points] == [(1.0, 2.0), (3.0, 4.0), (5.0, 6.0)]
    assert m.drivable_areas[0].id == "d:0" and len(m.drivable_areas[0].points) == 0
