"""Lane-map geometry: analytic cases, validation, and brute-force oracles on random maps."""

import math
from collections.abc import Sequence

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.lanes import LaneIndex, PolygonIndex, point_in_polygons
from graphsim.runtime.lanes import polygons as polygons_module
from graphsim.runtime.proto import pb


def lane(
    lane_id: str,
    points: Sequence[tuple[float, float]] | np.ndarray,
    successors: Sequence[str] = (),
    predecessors: Sequence[str] = (),
    width: float = 3.5,
) -> pb.Lane:
    return pb.Lane(
        id=lane_id,
        centerline=[pb.Point2(x=float(x), y=float(y)) for x, y in points],
        width=width,
        successors=list(successors),
        predecessors=list(predecessors),
    )


def polygon(poly_id: str, points: Sequence[tuple[float, float]] | np.ndarray) -> pb.Polygon:
    return pb.Polygon(id=poly_id, points=[pb.Point2(x=float(x), y=float(y)) for x, y in points])


def lane_map(lanes: Sequence[pb.Lane], drivable: Sequence[pb.Polygon] = (), crosswalks=()) -> pb.LaneMap:
    return pb.LaneMap(frame_id="map", lanes=list(lanes), drivable_areas=list(drivable), crosswalks=list(crosswalks))


def arc(radius_m: float, start_rad: float, end_rad: float, n: int = 181) -> np.ndarray:
    ang = np.linspace(start_rad, end_rad, n)
    return np.stack([radius_m * np.cos(ang), radius_m * np.sin(ang)], axis=1)


def grid_map(nx: int, ny: int, spacing_m: float = 100.0, points_per_lane: int = 6) -> pb.LaneMap:
    """A Manhattan grid: a lane per direction on every block edge, linked at each intersection.

    Every incoming lane of a node links to every outgoing lane except its own U-turn.
    """
    nodes = {(i, j): (i * spacing_m, j * spacing_m) for i in range(nx) for j in range(ny)}
    edges = []
    for i, j in nodes:
        for di, dj in ((1, 0), (0, 1)):
            if (i + di, j + dj) in nodes:
                edges += [((i, j), (i + di, j + dj)), ((i + di, j + dj), (i, j))]
    ident = {e: f"{e[0][0]}_{e[0][1]}-{e[1][0]}_{e[1][1]}" for e in edges}
    lanes = []
    for (u, v), lane_id in ident.items():
        a, b = np.array(nodes[u]), np.array(nodes[v])
        normal = np.array([(b - a)[1], -(b - a)[0]]) / spacing_m * 1.75  # right-hand traffic
        t = np.linspace(0.0, 1.0, points_per_lane)[:, None]
        succ = [ident[e] for e in edges if e[0] == v and e[1] != u]
        lanes.append(lane(lane_id, a + t * (b - a) + normal, successors=succ))
    return lane_map(lanes)


# --- brute-force references, written independently of the module under test --------------------


def ref_segment_dist(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M, S) distance from points to segments a->b, and the projection parameter."""
    ab = b - a
    len2 = (ab**2).sum(axis=1)
    with np.errstate(over="ignore", invalid="ignore"):
        t = ((q[:, None, :] - a[None]) * ab[None]).sum(axis=2) / np.where(len2 > 0, len2, 1.0)
    t = np.where(np.isfinite(t), t, 0.0)
    t = np.clip(t, 0.0, 1.0)
    foot = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(q[:, None, :] - foot, axis=2), t


def ref_lane_dists(q: np.ndarray, lines: Sequence[np.ndarray]) -> np.ndarray:
    """(M, L) distance from points to each polyline."""
    return np.stack([ref_segment_dist(q, c[:-1], c[1:])[0].min(axis=1) for c in lines], axis=1)


def ref_arclength(q: np.ndarray, line: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M,) arc length of each point's nearest point on the polyline, and (M,) whether that is
    ambiguous (equally near places at different arc lengths)."""
    d, t = ref_segment_dist(q, line[:-1], line[1:])
    seg_len = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s_all = np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])[None, :] + t * seg_len[None, :]
    near = d <= d.min(axis=1, keepdims=True) + 1e-7
    s_lo = np.where(near, s_all, np.inf).min(axis=1)
    s_hi = np.where(near, s_all, -np.inf).max(axis=1)
    return s_lo, s_hi - s_lo > 1e-6


def ref_inside(q: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Even-odd crossing test of one ring, a loop over its edges."""
    inside = np.zeros(len(q), dtype=bool)
    for k in range(len(ring)):
        (x1, y1), (x2, y2) = ring[k], ring[(k + 1) % len(ring)]
        straddles = (y1 > q[:, 1]) != (y2 > q[:, 1])
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            x_cross = (x2 - x1) * (q[:, 1] - y1) / (y2 - y1) + x1
        inside ^= straddles & (q[:, 0] < x_cross)
    return inside


def edge_dist(q: np.ndarray, ring: np.ndarray) -> np.ndarray:
    return ref_segment_dist(q, ring, np.roll(ring, -1, axis=0))[0].min(axis=1)


# --- analytic cases ------------------------------------------------------------------------------

STRAIGHT = lane_map([lane("east", [(0, 0), (50, 0), (100, 0)])])


@pytest.mark.parametrize(
    ("xy", "max_dist", "lane_idx", "dist"),
    [
        ((30.0, 2.0), 5.0, 0, 2.0),
        ((30.0, -4.0), 5.0, 0, 4.0),
        ((-3.0, 4.0), 10.0, 0, 5.0),  # beyond the start: distance to the end point
        ((30.0, 6.0), 5.0, -1, math.inf),
        ((30.0, 5.0), 5.0, 0, 5.0),  # "within" includes the boundary
        ((1000.0, 0.0), math.inf, 0, 900.0),  # far outside the grid
        ((1000.0, 0.0), 50.0, -1, math.inf),
    ],
    ids=["beside", "other-side", "before-start", "too-far", "at-max-dist", "outside-grid-inf", "outside-grid"],
)
def test_nearest_lane_straight(xy, max_dist, lane_idx, dist):
    idx = LaneIndex.from_proto(STRAIGHT)
    got_lane, got_dist = idx.nearest_lane(np.array([xy]), max_dist)
    assert got_lane.dtype == np.int64 and got_dist.dtype == np.float64
    assert got_lane.tolist() == [lane_idx]
    assert got_dist[0] == pytest.approx(dist)


def test_nearest_lane_prefers_lowest_index_on_ties():
    idx = LaneIndex.from_proto(lane_map([lane("north", [(0, 2), (10, 2)]), lane("south", [(10, -2), (0, -2)])]))
    got, dist = idx.nearest_lane(np.array([[5.0, 0.0], [5.0, -0.5]]), 10.0)
    assert got.tolist() == [0, 1]
    np.testing.assert_allclose(dist, [2.0, 1.5])


@pytest.mark.parametrize(
    ("ref_x", "query_x", "expected"),
    [(40.0, 60.0, 20.0), (40.0, 30.0, -10.0), (40.0, 40.0, 0.0), (40.0, -5.0, -40.0), (40.0, 130.0, 60.0)],
    ids=["ahead", "behind", "same", "before-lane-start-clamps", "after-lane-end-clamps"],
)
def test_along_lane_straight(ref_x, query_x, expected):
    idx = LaneIndex.from_proto(STRAIGHT)
    got = idx.along_lane_m(np.array([0]), np.array([[ref_x, 3.0]]), np.array([[[query_x, -1.0]]]), reach_m=20.0)
    assert got.shape == (1, 1) and got.dtype == np.float64
    assert got[0, 0] == pytest.approx(expected)


@pytest.mark.parametrize(
    ("counter_clockwise", "car_offset_m", "expected_m"),
    [(True, -10.0, -10.0), (True, 10.0, 10.0), (False, -10.0, 10.0), (False, 10.0, -10.0)],
    ids=["ccw-car-up-lane", "ccw-car-down-lane", "cw-car-angle-below", "cw-car-angle-above"],
)
def test_along_lane_quarter_circle(counter_clockwise, car_offset_m, expected_m):
    """Quarter circle R = 30 m; pedestrian beside it at 45 degrees; car 10 m of arc either way."""
    radius = 30.0
    points = arc(radius, 0.0, math.pi / 2)
    idx = LaneIndex.from_proto(lane_map([lane("curve", points if counter_clockwise else points[::-1])]))
    ped = np.array([[33.0 * math.cos(math.pi / 4), 33.0 * math.sin(math.pi / 4)]])
    lane_idx, dist = idx.nearest_lane(ped, 30.0)
    assert lane_idx.tolist() == [0] and dist[0] == pytest.approx(3.0, abs=0.01)
    car_angle = math.pi / 4 + car_offset_m / radius  # arc length = R * angle
    car = np.array([[[29.0 * math.cos(car_angle), 29.0 * math.sin(car_angle)]]])
    got = idx.along_lane_m(lane_idx, ped, car, reach_m=20.0)
    assert got[0, 0] == pytest.approx(expected_m, abs=0.1)


CHAIN = lane_map([lane("A", [(0, 0), (50, 0)], successors=["B"]), lane("B", [(50, 0), (75, 0), (100, 0)])])
CHAIN_PRED_ONLY = lane_map([lane("A", [(0, 0), (50, 0)]), lane("B", [(50, 0), (75, 0), (100, 0)], predecessors=["A"])])


@pytest.mark.parametrize("the_map", [CHAIN, CHAIN_PRED_ONLY], ids=["successor-field", "predecessor-field"])
@pytest.mark.parametrize(
    ("ref_lane", "ref_x", "query_x", "reach", "expected"),
    [
        (0, 40.0, 70.0, 20.0, 30.0),  # query on the successor
        (0, 40.0, 70.0, 5.0, 30.0),  # a direct successor is inside any reach > 0
        (0, 40.0, 70.0, 0.0, 10.0),  # reach 0: the corridor is A alone, the query clamps to A's end
        (1, 70.0, 40.0, 20.0, -30.0),  # query on the predecessor
        (1, 70.0, 40.0, 0.0, -20.0),
    ],
    ids=["succ", "succ-short-reach", "succ-reach-0", "pred", "pred-reach-0"],
)
def test_along_lane_chain(the_map, ref_lane, ref_x, query_x, reach, expected):
    idx = LaneIndex.from_proto(the_map)
    assert idx.successors == ((1,), ()) and idx.predecessors == ((), (0,))
    got = idx.along_lane_m(np.array([ref_lane]), np.array([[ref_x, 1.0]]), np.array([[[query_x, -0.5]]]), reach)
    assert got[0, 0] == pytest.approx(expected)


def test_along_lane_caches_corridors_per_reach():
    idx = LaneIndex.from_proto(CHAIN)
    args = (np.array([0, 0]), np.array([[40.0, 0.0], [40.0, 0.0]]), np.array([[[70.0, 0.0]], [[90.0, 0.0]]]))
    np.testing.assert_allclose(idx.along_lane_m(*args, reach_m=0.0), [[10.0], [10.0]])
    np.testing.assert_allclose(idx.along_lane_m(*args, reach_m=30.0), [[30.0], [50.0]])
    np.testing.assert_allclose(idx.along_lane_m(*args, reach_m=0.0), [[10.0], [10.0]])


def test_along_lane_long_chain_stops_after_reach():
    """A -> B -> C -> D, 10 m each: reach 15 from A covers B and C (gaps 0 and 10), not D (gap 20)."""
    lanes = [
        lane(n, [(10 * i, 0), (10 * i + 10, 0)], successors=[s] if s else [])
        for i, (n, s) in enumerate([("A", "B"), ("B", "C"), ("C", "D"), ("D", "")])
    ]
    idx = LaneIndex.from_proto(lane_map(lanes))
    got = idx.along_lane_m(np.array([0]), np.array([[5.0, 0.0]]), np.array([[[25.0, 0.0], [35.0, 0.0]]]), 15.0)
    np.testing.assert_allclose(got, [[20.0, 25.0]])  # the query on D clamps to C's end at s = 30


BRANCH = lane_map(
    [
        lane("in", [(0, 0), (50, 0)], successors=["straight", "left"]),
        lane("straight", [(50, 0), (100, 0)]),
        lane("left", arc(20.0, -math.pi / 2, 0.0) + np.array([50.0, 20.0])),  # from (50, 0) to (70, 20)
        lane("before", [(-40, 0), (0, 0)], successors=["in"]),
    ]
)


@pytest.mark.parametrize(
    ("query", "expected"),
    [
        ((80.0, 0.5), 40.0),
        ((70.0, 25.0), 10.0 + 20.0 * math.pi / 2),  # 5 m past the end of the left turn: clamps to it
        ((50.0 + 20.0 * math.sin(math.pi / 4), 20.0 - 20.0 * math.cos(math.pi / 4)), 10.0 + 5.0 * math.pi),
        ((-30.0, 1.0), -70.0),
    ],
    ids=["straight-branch", "left-branch-past-end", "left-branch-mid-turn", "predecessor"],
)
def test_along_lane_branching_successors(query, expected):
    idx = LaneIndex.from_proto(BRANCH)
    got = idx.along_lane_m(np.array([0]), np.array([[40.0, -2.0]]), np.array([[query]]), reach_m=50.0)
    assert got[0, 0] == pytest.approx(expected, abs=0.01)


def test_along_lane_diamond_takes_shortest_offset():
    """A -> B (10 m) -> D and A -> C (20 m detour) -> D: D starts 10 m after A's end."""
    idx = LaneIndex.from_proto(
        lane_map(
            [
                lane("A", [(0, 0), (10, 0)], successors=["B", "C"]),
                lane("B", [(10, 0), (20, 0)], successors=["D"]),
                lane("C", [(10, 0), (15, -5), (20, 0)], successors=["D"]),  # 2 * 5 sqrt(2) ≈ 14.1 m
                lane("D", [(20, 0), (40, 0)]),
            ]
        )
    )
    got = idx.along_lane_m(np.array([0]), np.array([[0.0, 0.0]]), np.array([[[30.0, 0.0], [15.0, -5.0]]]), 100.0)
    np.testing.assert_allclose(got, [[30.0, 10.0 + 5.0 * math.sqrt(2.0)]])


def test_along_lane_loop_places_each_lane_once():
    """A ring of four 10 m lanes: with a long reach every lane is included, on its nearer side."""
    square = [(0, 0), (10, 0), (10, 10), (0, 10)]
    names = "NESW"
    lanes = [lane(names[i], [square[i], square[(i + 1) % 4]], successors=[names[(i + 1) % 4]]) for i in range(4)]
    idx = LaneIndex.from_proto(lane_map(lanes))
    q = np.array([[[10.0, 5.0], [5.0, 10.0], [0.0, 5.0]]])  # 2nd lane ahead; 3rd: equal gaps, ahead; 4th behind
    got = idx.along_lane_m(np.array([0]), np.array([[0.0, 0.0]]), q, reach_m=1000.0)
    np.testing.assert_allclose(got, [[15.0, 25.0, -5.0]])


def test_along_lane_batches_rows_independently():
    idx = LaneIndex.from_proto(BRANCH)
    refs = np.array([[40.0, 0.0], [60.0, 0.0], [-20.0, 0.0]])
    queries = np.array([[[80.0, 0.0], [10.0, 0.0]], [[90.0, 0.0], [10.0, 0.0]], [[-30.0, 0.0], [45.0, 0.0]]])
    got = idx.along_lane_m(np.array([0, 1, 3]), refs, queries, reach_m=60.0)
    np.testing.assert_allclose(got, [[40.0, -30.0], [30.0, -50.0], [-10.0, 65.0]])
    single = [
        idx.along_lane_m(np.array([k]), refs[i : i + 1], queries[i : i + 1], 60.0) for i, k in enumerate([0, 1, 3])
    ]
    np.testing.assert_array_equal(got, np.concatenate(single))


def test_project_to_corridor_reports_distance():
    idx = LaneIndex.from_proto(CHAIN)
    s, d = idx.project_to_corridor(np.array([0]), np.array([[[70.0, 3.0], [-4.0, 3.0]]]), reach_m=10.0)
    np.testing.assert_allclose(s, [[70.0, 0.0]])
    np.testing.assert_allclose(d, [[3.0, 5.0]])


U_SHAPE = [(0, 0), (30, 0), (30, 30), (20, 30), (20, 10), (10, 10), (10, 30), (0, 30)]


@pytest.mark.parametrize(
    ("xy", "inside"),
    [
        ((5.0, 20.0), True),
        ((25.0, 20.0), True),
        ((15.0, 5.0), True),
        ((15.0, 20.0), False),
        ((40.0, 5.0), False),
        ((15.0, 31.0), False),
        ((-1.0, 10.0), False),
    ],
    ids=["left-arm", "right-arm", "base", "notch", "right-of", "above-notch", "left-of"],
)
def test_concave_drivable_polygon(xy, inside):
    idx = LaneIndex.from_proto(lane_map([lane("l", [(5, 0), (5, 30)])], drivable=[polygon("u", U_SHAPE)]))
    assert idx.is_drivable(np.array([xy])).tolist() == [inside]


def test_overlapping_polygons_are_a_union():
    square = np.array([(0, 0), (10, 0), (10, 10), (0, 10)], dtype=float)
    got = point_in_polygons(np.array([[7.0, 7.0], [2.0, 2.0], [12.0, 12.0], [20.0, 20.0]]), [square, square + 5.0])
    assert got.tolist() == [True, True, True, False]
    mask = PolygonIndex([square, square + 5.0]).mask(np.array([[7.0, 7.0], [2.0, 2.0]]))
    assert mask.tolist() == [[True, True], [True, False]]


def test_crosswalks():
    idx = LaneIndex.from_proto(lane_map([], crosswalks=[polygon("cw", [(0, -5), (3, -5), (3, 5), (0, 5)])]))
    assert idx.crosswalks.ids == ("cw",)
    assert idx.in_crosswalk(np.array([[1.0, 0.0], [4.0, 0.0]])).tolist() == [True, False]
    assert idx.is_drivable(np.array([[1.0, 0.0]])).tolist() == [False]  # crosswalks are not drivable areas


@pytest.mark.parametrize(
    ("xy", "drivable"),
    [
        ((10.0, 1.7), True),
        ((10.0, 1.75), True),
        ((10.0, 1.8), False),
        ((10.0, -1.7), True),
        ((110.0, 0.0), False),
        ((60.0, 3.9), True),
    ],
    ids=["inside-half-width", "at-half-width", "outside-half-width", "other-side", "past-the-end", "wide-lane"],
)
def test_is_drivable_falls_back_to_lane_width(xy, drivable):
    idx = LaneIndex.from_proto(
        lane_map([lane("a", [(0, 0), (50, 0)], width=3.5), lane("b", [(50, 0), (100, 0)], width=8.0)])
    )
    assert idx.is_drivable(np.array([xy])).tolist() == [drivable]


def test_lane_wider_than_search_radius():
    idx = LaneIndex.from_proto(lane_map([lane("wide", [(0, 0), (100, 0)], width=60.0)]), cell_size_m=5.0)
    assert idx.is_drivable(np.array([[50.0, 29.0], [50.0, 31.0]])).tolist() == [True, False]


def test_empty_map():
    idx = LaneIndex.from_proto(pb.LaneMap())
    assert idx.num_lanes == 0 and idx.lane_ids == ()
    got, dist = idx.nearest_lane(np.array([[0.0, 0.0], [5.0, 5.0]]), math.inf)
    assert got.tolist() == [-1, -1] and np.isinf(dist).all()
    assert idx.is_drivable(np.zeros((3, 2))).tolist() == [False] * 3
    assert idx.in_crosswalk(np.zeros((1, 2))).tolist() == [False]
    assert idx.along_lane_m(np.zeros(0, dtype=np.int64), np.zeros((0, 2)), np.zeros((0, 4, 2)), 20.0).shape == (0, 4)
    with pytest.raises(GraphsimInputError, match="lane_idx"):
        idx.along_lane_m(np.array([0]), np.zeros((1, 2)), np.zeros((1, 1, 2)), 20.0)


def test_empty_queries():
    idx = LaneIndex.from_proto(STRAIGHT)
    got, dist = idx.nearest_lane(np.zeros((0, 2)), 10.0)
    assert got.shape == dist.shape == (0,)
    assert idx.is_drivable(np.zeros((0, 2))).shape == (0,)
    assert idx.along_lane_m(np.array([0]), np.zeros((1, 2)), np.zeros((1, 0, 2)), 20.0).shape == (1, 0)


def test_attributes():
    idx = LaneIndex.from_proto(BRANCH)
    assert idx.num_lanes == 4 and idx.lane_ids == ("in", "straight", "left", "before")
    np.testing.assert_allclose(idx.lane_length_m, [50.0, 50.0, 10.0 * math.pi, 40.0], rtol=1e-4)
    np.testing.assert_allclose(idx.lane_width_m, [3.5] * 4)
    assert idx.successors == ((1, 2), (), (), (0,)) and idx.predecessors == ((3,), (0,), (0,), ())
    assert idx.centerline(0).tolist() == [[0.0, 0.0], [50.0, 0.0]]
    assert idx.dangling_references == ()


def test_dangling_references_are_dropped_and_listed():
    the_map = lane_map([lane("a", [(0, 0), (1, 0)], successors=["gone"], predecessors=["also-gone"])])
    with pytest.warns(UserWarning, match="dropped 2"):
        idx = LaneIndex.from_proto(the_map)
    assert idx.dangling_references == (("a", "successors", "gone"), ("a", "predecessors", "also-gone"))
    assert idx.successors == ((),) and idx.predecessors == ((),)


NAN = math.nan


@pytest.mark.parametrize(
    ("lanes", "drivable", "match"),
    [
        ([lane("a", [(0, 0), (NAN, 1)])], [], r"lane 'a' .*field 'centerline'\[1\] has non-finite"),
        ([lane("a", [(0, 0), (math.inf, 1)])], [], r"lane 'a' .*field 'centerline'\[1\] has non-finite"),
        ([lane("a", [(0, 0), (1e300, 1)])], [], r"lane 'a' .*'centerline'\[1\] has .* beyond the bound of 1e\+06"),
        ([], [polygon("p", [(0, 0), (1, 0), (0, -3e6)])], r"drivable_areas\[0\] .*field 'points'\[2\] has .* beyond"),
        (
            [lane("a", [(0, 0), (1, 0)]), lane("a", [(0, 1), (1, 1)])],
            [],
            r"lanes\[1\] field 'id': duplicate lane id 'a'",
        ),
        ([lane("", [(0, 0), (1, 0)])], [], r"lanes\[0\] field 'id' is empty"),
        ([lane("a", [(0, 0), (1, 0)], width=-1.0)], [], r"lane 'a' .*field 'width'"),
        ([lane("a", [(0, 0), (1, 0)], width=NAN)], [], r"lane 'a' .*field 'width'"),
        ([], [polygon("p", [(0, 0), (1, 0), (NAN, 1)])], r"drivable_areas\[0\] \(id 'p'\) field 'points'\[2\]"),
    ],
    ids=[
        "nan-point",
        "inf-point",
        "huge-point",
        "far-polygon-point",
        "duplicate-id",
        "empty-id",
        "negative-width",
        "nan-width",
        "polygon-nan",
    ],
)
def test_validation_errors(lanes, drivable, match):
    with pytest.raises(GraphsimInputError, match=match):
        LaneIndex.from_proto(lane_map(lanes, drivable))


@pytest.mark.parametrize("field", ["successors", "predecessors"])
def test_strict_rejects_unknown_lane_reference(field):
    bad = lane("a", [(0, 0), (1, 0)], **{field: ["nope"]})
    with pytest.raises(GraphsimInputError, match=f"lane 'a' field '{field}': no lane with id 'nope'"):
        LaneIndex.from_proto(lane_map([bad]), strict=True)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda idx: idx.nearest_lane(np.zeros((2, 3)), 1.0), "xy_m must have shape"),
        (lambda idx: idx.nearest_lane(np.array([[NAN, 0.0]]), 1.0), "xy_m contains non-finite"),
        (lambda idx: idx.nearest_lane(np.zeros((1, 2)), -1.0), "max_dist_m"),
        (lambda idx: idx.nearest_lane(np.zeros((1, 2)), NAN), "max_dist_m"),
        (lambda idx: idx.is_drivable(np.zeros(2)), "xy_m must have shape"),
        (lambda idx: idx.along_lane_m(np.array([1]), np.zeros((1, 2)), np.zeros((1, 1, 2)), 1.0), "lane_idx"),
        (lambda idx: idx.along_lane_m(np.array([0.5]), np.zeros((1, 2)), np.zeros((1, 1, 2)), 1.0), "lane_idx"),
        (lambda idx: idx.along_lane_m(np.array([0]), np.zeros((2, 2)), np.zeros((1, 1, 2)), 1.0), "disagree on P"),
        (lambda idx: idx.along_lane_m(np.array([0]), np.zeros((1, 2)), np.zeros((1, 2)), 1.0), "query_xy_m must"),
        (lambda idx: idx.along_lane_m(np.array([0]), np.zeros((1, 2)), np.zeros((1, 1, 2)), -1.0), "reach_m"),
        (lambda idx: idx.along_lane_m(np.array([0]), np.zeros((1, 2)), np.full((1, 1, 2), NAN), 1.0), "non-finite"),
    ],
    ids=[
        "bad-shape",
        "nan-point",
        "negative-max-dist",
        "nan-max-dist",
        "drivable-bad-shape",
        "lane-out-of-range",
        "float-lane-idx",
        "p-mismatch",
        "query-not-3d",
        "negative-reach",
        "nan-query",
    ],
)
def test_query_validation(call, match):
    with pytest.raises(GraphsimInputError, match=match):
        call(LaneIndex.from_proto(STRAIGHT))


@pytest.mark.parametrize(
    ("cell", "radius"), [(10.0, None), (1.0, 0.5), (50.0, 30.0)], ids=["default", "fine", "coarse"]
)
def test_grid_map_matches_brute_force(cell, radius):
    the_map = grid_map(6, 5)
    idx = LaneIndex.from_proto(the_map, cell_size_m=cell, search_radius_m=radius)
    lines = [np.array([(p.x, p.y) for p in ln.centerline]) for ln in the_map.lanes]
    q = np.random.default_rng(0).uniform(-80.0, 580.0, size=(500, 2))
    want = ref_lane_dists(q, lines)
    for max_dist in (3.0, 30.0, math.inf):
        got, dist = idx.nearest_lane(q, max_dist)
        best = want.min(axis=1)
        np.testing.assert_allclose(dist, np.where(best <= max_dist, best, np.inf), rtol=0, atol=1e-9)
        hit = got >= 0
        np.testing.assert_allclose(want[hit, got[hit]], best[hit], rtol=0, atol=1e-9)


def test_grid_map_corridor_turns():
    """On the grid, a query just past an intersection on any outgoing lane is 'ahead'."""
    idx = LaneIndex.from_proto(grid_map(3, 3))
    ref_lane = idx.lane_ids.index("0_1-1_1")  # eastbound into the centre node (100, 100)
    ped = np.array([[50.0, 100.0]])
    q = np.array([[[110.0, 98.25], [101.75, 110.0], [98.25, 90.0], [90.0, 98.25]]])  # east, north, south, behind
    got = idx.along_lane_m(np.array([ref_lane]), ped, q, reach_m=20.0)
    np.testing.assert_allclose(got, [[60.0, 60.0, 60.0, 40.0]])


# --- properties against brute force on random maps ------------------------------------------------

coord = st.floats(-60.0, 60.0, allow_nan=False, allow_infinity=False)
point = st.tuples(coord, coord)
polyline = st.lists(point, min_size=2, max_size=6)
queries = st.lists(st.tuples(st.floats(-150.0, 150.0), st.floats(-150.0, 150.0)), min_size=1, max_size=30)
PROPERTY = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@PROPERTY
@given(
    lines=st.lists(polyline, min_size=1, max_size=6),
    q=queries,
    cell=st.floats(0.5, 40.0),
    radius=st.one_of(st.none(), st.floats(0.1, 40.0)),
    max_dist=st.one_of(st.sampled_from([0.0, 1.0, 5.0, 30.0, math.inf]), st.floats(0.0, 200.0)),
)
def test_nearest_lane_matches_brute_force(lines, q, cell, radius, max_dist):
    lines = [np.array(c) for c in lines]
    idx = LaneIndex.from_proto(lane_map([lane(f"l{i}", c) for i, c in enumerate(lines)]), cell, radius)
    q = np.array(q)
    got, dist = idx.nearest_lane(q, max_dist)
    want = ref_lane_dists(q, lines)
    best = want.min(axis=1)
    clear = np.abs(best - max_dist) > 1e-9  # boundary cases may round either way
    np.testing.assert_array_equal((got >= 0)[clear], (best <= max_dist)[clear])
    hit = got >= 0
    np.testing.assert_allclose(dist[hit], best[hit], rtol=0, atol=1e-9)
    np.testing.assert_allclose(want[hit, got[hit]], best[hit], rtol=0, atol=1e-9)
    assert np.isinf(dist[~hit]).all()


@PROPERTY
@given(
    rings=st.lists(st.lists(point, min_size=3, max_size=9), min_size=1, max_size=4),
    q=queries,
    band=st.floats(0.5, 40.0),
)
def test_is_drivable_matches_brute_force(rings, q, band):
    rings = [np.array(r) for r in rings]
    idx = LaneIndex.from_proto(lane_map([], drivable=[polygon(f"p{i}", r) for i, r in enumerate(rings)]), band)
    q = np.array(q)
    want = np.zeros(len(q), dtype=bool)
    clear = np.ones(len(q), dtype=bool)
    for r in rings:
        want |= ref_inside(q, r)
        clear &= edge_dist(q, r) > 1e-6  # points on an edge may fall either side
    np.testing.assert_array_equal(idx.is_drivable(q)[clear], want[clear])


@PROPERTY
@given(
    lines=st.lists(polyline, min_size=1, max_size=5),
    widths=st.lists(st.floats(0.0, 30.0), min_size=5, max_size=5),
    q=queries,
    cell=st.floats(0.5, 40.0),
)
def test_lane_width_fallback_matches_brute_force(lines, widths, q, cell):
    lines = [np.array(c) for c in lines]
    widths = np.array(widths[: len(lines)])
    idx = LaneIndex.from_proto(
        lane_map([lane(f"l{i}", c, width=w) for i, (c, w) in enumerate(zip(lines, widths, strict=True))]), cell
    )
    q = np.array(q)
    margin = ref_lane_dists(q, lines) - widths / 2
    clear = (np.abs(margin) > 1e-9).all(axis=1)
    np.testing.assert_array_equal(idx.is_drivable(q)[clear], (margin <= 0).any(axis=1)[clear])


@PROPERTY
@given(line=polyline, ref=st.lists(point, min_size=1, max_size=4), q=queries, reach=st.floats(0.0, 100.0))
def test_along_lane_single_lane_matches_brute_force(line, ref, q, reach):
    line = np.array(line)
    idx = LaneIndex.from_proto(lane_map([lane("only", line)]))
    ref, q = np.array(ref), np.array(q)
    got = idx.along_lane_m(np.zeros(len(ref), dtype=np.int64), ref, np.broadcast_to(q, (len(ref), *q.shape)), reach)
    s_q, ambiguous_q = ref_arclength(q, line)
    s_r, ambiguous_r = ref_arclength(ref, line)
    # a point equally near two places of the lane may take either; everything else must agree
    rows, cols = ~ambiguous_r, ~ambiguous_q
    np.testing.assert_allclose(got[np.ix_(rows, cols)], (s_q[None, :] - s_r[:, None])[np.ix_(rows, cols)], atol=1e-6)


def test_zero_length_lane_and_segments():
    """Repeated centreline points (a zero-length segment, a zero-length lane) behave as points."""
    idx = LaneIndex.from_proto(
        lane_map(
            [
                lane("dot", [(0, 0), (0, 0)], successors=["line"]),
                lane("line", [(0, 0), (10, 0), (10, 0), (20, 0)]),
            ]
        )
    )
    np.testing.assert_allclose(idx.lane_length_m, [0.0, 20.0])
    got, dist = idx.nearest_lane(np.array([[-3.0, 4.0], [15.0, 1.0]]), 10.0)
    assert got.tolist() == [0, 1]
    np.testing.assert_allclose(dist, [5.0, 1.0])
    along = idx.along_lane_m(
        np.array([0, 1]), np.array([[1.0, 1.0], [12.0, 0.0]]), np.array([[[15.0, 0.0]], [[5.0, 0.0]]]), 5.0
    )
    np.testing.assert_allclose(along, [[15.0], [-7.0]])


def test_polygon_index_rejects_bad_rings():
    with pytest.raises(GraphsimInputError, match=r"polygons\[1\] \(id '1'\): needs an \(n >= 3, 2\)"):
        point_in_polygons(np.zeros((1, 2)), [np.zeros((3, 2)), np.zeros((2, 2))])
    with pytest.raises(GraphsimInputError, match="non-finite"):
        PolygonIndex([np.array([(0.0, 0.0), (1.0, 0.0), (math.nan, 1.0)])])


def test_nearest_lane_padded_and_flat_candidate_paths_agree_with_brute_force():
    """Points in cells of similar size take a padded candidate block, a mix of crowded and empty
    cells the flat pair list; both are exact and pick the lowest lane index on ties."""
    # 30 lanes fanning out of one point make one crowded cell; one far lane keeps the grid wide
    fan = [
        lane(f"f{i}", [(0.0, 0.0), (40.0 * math.cos(a), 40.0 * math.sin(a))])
        for i, a in enumerate(np.linspace(0, 1, 30))
    ]
    lines = [np.array([(p.x, p.y) for p in ln.centerline]) for ln in fan] + [np.array([(300.0, 300.0), (310.0, 300.0)])]
    idx = LaneIndex.from_proto(lane_map([*fan, lane("far", lines[-1])]))
    one = np.array([[0.5, 0.2]])  # a single point: padded
    mixed = np.concatenate([one, np.random.default_rng(1).uniform(150.0, 250.0, (40, 2))])  # mostly empty cells: flat
    for q in (one, mixed, np.zeros((3, 2))):  # the origin: every fan lane at distance 0, lane 0 wins
        for max_dist in (5.0, math.inf):
            got, dist = idx.nearest_lane(q, max_dist)
            want = ref_lane_dists(q, lines)
            best = want.min(axis=1)
            np.testing.assert_allclose(dist, np.where(best <= max_dist, best, np.inf), rtol=0, atol=1e-9)
            first_best = np.argmax(want <= best[:, None] + 1e-12, axis=1)
            np.testing.assert_array_equal(got, np.where(best <= max_dist, first_best, -1))


# --- the batched fast paths equal the general queries bit for bit ---------------------------------


def _fan_map() -> pb.LaneMap:
    """30 lanes fanning out of the origin (one crowded cell, exact ties there) and one far lane."""
    fan = [
        lane(f"f{i}", [(0.0, 0.0), (40.0 * math.cos(a), 40.0 * math.sin(a))])
        for i, a in enumerate(np.linspace(0, 1, 30))
    ]
    return lane_map([*fan, lane("far", [(300.0, 300.0), (310.0, 300.0)])])


@pytest.mark.parametrize("the_map", [grid_map(6, 5), _fan_map(), STRAIGHT], ids=["grid", "fan", "straight"])
@pytest.mark.parametrize("max_dist", [3.0, 10.0, 30.0, 250.0, 1e6, math.inf])
def test_nearest_lane_and_arc_equal_nearest_lane_and_the_reference_projection(the_map, max_dist):
    """Lanes as nearest_lane gives them; arc lengths bit-identical to along_lane_m's reference projection
    (project_to_corridor at reach 0), whether one grid exact to max_dist answers or the grid levels do."""
    idx = LaneIndex.from_proto(the_map)
    rng = np.random.default_rng(5)
    q = np.concatenate([rng.uniform(-80.0, 580.0, (400, 2)), np.zeros((3, 2)), [[0.5, 0.2], [5e3, 5e3]]])
    lane_idx, s_m = idx.nearest_lane_and_arc_m(q, max_dist)
    np.testing.assert_array_equal(lane_idx, idx.nearest_lane(q, max_dist)[0])
    hit = lane_idx >= 0
    want, _ = idx.project_to_corridor(lane_idx[hit], q[hit, None, :], 0.0)
    np.testing.assert_array_equal(s_m[hit], want[:, 0])
    assert np.isnan(s_m[~hit]).all()
    assert lane_idx.dtype == np.int64


def test_nearest_lane_and_arc_validation_and_empty_inputs():
    idx = LaneIndex.from_proto(STRAIGHT)
    with pytest.raises(GraphsimInputError, match="max_dist_m"):
        idx.nearest_lane_and_arc_m(np.zeros((1, 2)), -1.0)
    with pytest.raises(GraphsimInputError, match="non-finite"):
        idx.nearest_lane_and_arc_m(np.array([[NAN, 0.0]]), 1.0)
    lane_idx, s_m = idx.nearest_lane_and_arc_m(np.zeros((0, 2)), 30.0)
    assert lane_idx.shape == s_m.shape == (0,)
    lane_idx, s_m = LaneIndex.from_proto(lane_map([])).nearest_lane_and_arc_m(np.zeros((2, 2)), 30.0)
    assert lane_idx.tolist() == [-1, -1] and np.isnan(s_m).all()
    idx.prepare_lane_search(30.0)  # builds the grid now; the query then agrees with nearest_lane
    assert idx.nearest_lane_and_arc_m(np.array([[30.0, 2.0]]), 30.0)[0].tolist() == [0]


@pytest.mark.parametrize("reach", [0.0, 20.0, 150.0], ids=["lane-only", "few-segments", "many-segments"])
def test_corridor_arcs_equal_project_to_corridor(reach):
    """Bit-identical to project_to_corridor with K = 1, for corridors narrow (a scan over columns) and
    wide (argmin), ties included (points repeated and on segment joints)."""
    idx = LaneIndex.from_proto(grid_map(4, 3))
    rng = np.random.default_rng(7)
    lane_idx = rng.integers(0, idx.num_lanes, 500)
    q = np.concatenate([rng.uniform(-50.0, 350.0, (480, 2)), np.full((10, 2), 100.0), np.full((10, 2), 101.75)])
    got = idx.corridor_arcs_m(lane_idx, q, reach)
    np.testing.assert_array_equal(got, idx.project_to_corridor(lane_idx, q[:, None, :], reach)[0][:, 0])
    assert idx.corridor_arcs_m(np.zeros(0, dtype=np.int64), np.zeros((0, 2)), reach).shape == (0,)
    with pytest.raises(GraphsimInputError, match="rows for"):
        idx.corridor_arcs_m(lane_idx[:3], q[:2], reach)
    with pytest.raises(GraphsimInputError, match="lane_idx"):
        idx.corridor_arcs_m(np.array([idx.num_lanes]), q[:1], reach)


@pytest.mark.parametrize(("reach", "lanes"), [(20.0, "all"), (150.0, "all"), (20.0, "narrow")])
def test_corridor_arcs_of_few_column_corridors_equal_project_to_corridor(reach, lanes):
    """Single-segment lanes: corridors of at most 4 segments go column by column (the whole table, or
    the requested lanes' part of a wider one), bit-identical to project_to_corridor, ties included."""
    idx = LaneIndex.from_proto(grid_map(5, 1 if lanes == "all" else 2, points_per_lane=2))
    rng = np.random.default_rng(11)
    lane_idx = rng.integers(0, idx.num_lanes, 600)
    if lanes == "narrow":  # the lanes at a corner node: corridors of 3 or 4 segments (others: 5)
        corners = {"0_0", "0_1", "4_0", "4_1"}
        narrow = np.array([j for j, name in enumerate(idx.lane_ids) if corners & set(name.split("-"))])
        assert narrow.size == 12
        lane_idx = narrow[lane_idx % narrow.size]
    q = np.concatenate([rng.uniform(-50.0, 450.0, (560, 2)), np.full((20, 2), 100.0), np.full((20, 2), 101.75)])
    q[:560, 1] = rng.uniform(-30.0, 130.0, 560)
    got = idx.corridor_arcs_m(lane_idx, q, reach)
    np.testing.assert_array_equal(got, idx.project_to_corridor(lane_idx, q[:, None, :], reach)[0][:, 0])


def test_unchecked_queries_equal_checked():
    """check=False (callers with validated arrays, e.g. F-ordered views of (2, M) planes) answers bit
    for bit as the checked queries."""
    the_map = grid_map(4, 3)
    the_map.drivable_areas.append(polygon("road", [(-5.0, -5.0), (305.0, -5.0), (305.0, 5.0), (-5.0, 5.0)]))
    idx = LaneIndex.from_proto(the_map)
    rng = np.random.default_rng(5)
    q = rng.uniform(-50.0, 350.0, (400, 2))
    q_f = np.ascontiguousarray(q.T).T  # x and y contiguous
    lane_idx = rng.integers(0, idx.num_lanes, 400)
    np.testing.assert_array_equal(idx.is_drivable(q_f, check=False), idx.is_drivable(q))
    assert idx.is_drivable(q).any() and not idx.is_drivable(q).all()
    got, want = idx.nearest_lane_and_arc_m(q_f, 30.0, check=False), idx.nearest_lane_and_arc_m(q, 30.0)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    for reach in (0.0, 20.0):
        np.testing.assert_array_equal(
            idx.corridor_arcs_m(lane_idx, q_f, reach, check=False), idx.corridor_arcs_m(lane_idx, q, reach)
        )


@pytest.mark.parametrize("rows", ["edge-ends", "bands"])
@pytest.mark.parametrize("num_polygons", [1, 6, 9, 17, 40, 64, 65, 300])
def test_contains_equals_mask_any(num_polygons, rows, monkeypatch):
    """contains (parities as bits, in cells whose rows split at every edge end or, with too many
    ends, uniform bands) answers exactly as mask().any, on edges and vertices too, for every bit
    width; beyond 64 polygons as the OR of groups of at most 64, each asked for the points in its box."""
    if rows == "bands":
        monkeypatch.setattr(polygons_module, "_MAX_CELL_ROWS", 1)
    rng = np.random.default_rng(num_polygons)
    rings = [rng.normal(0.0, 8.0, (rng.integers(3, 9), 2)) + rng.uniform(-60.0, 60.0, 2) for _ in range(num_polygons)]
    rings[0] = np.round(rings[0])  # horizontal and vertical edges
    index = PolygonIndex(rings, band_m=5.0)
    if num_polygons <= 64:
        assert index._cell_rows_split == (rows == "edge-ends")
    on_edges = [r + rng.random((len(r), 1)) * (np.roll(r, -1, axis=0) - r) for r in rings]
    q = np.concatenate(
        [rng.uniform(-80.0, 80.0, (3000, 2)), *rings, *on_edges, np.round(rng.uniform(-60, 60, (500, 2)))]
    )
    np.testing.assert_array_equal(index.contains(q), index.mask(q).any(axis=1))
    assert index.contains(np.zeros((0, 2))).shape == (0,)
    assert len(index._groups) == (0 if num_polygons <= 64 else -(-num_polygons // 64))


def test_spatial_groups_partition_the_polygons_into_compact_groups():
    """Groups of at most 64 that together hold every polygon once; on a 40 x 40 grid of unit squares
    the groups' boxes together cover under 3 maps' areas (a random grouping: about 25, one per group)."""
    rng = np.random.default_rng(3)
    square = np.array([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)])
    cells = rng.permutation([(i, j) for i in range(40) for j in range(40)])
    rings = [square + 3.0 * cell for cell in cells]
    groups = polygons_module.spatial_groups(rings, 64)
    assert len(groups) == 25 and all(len(g) <= 64 for g in groups)
    assert sorted(np.concatenate(groups).tolist()) == list(range(1600))
    spans = [np.ptp(np.concatenate([rings[i] for i in g]), axis=0) for g in groups]
    assert sum(float(w * h) for w, h in spans) < 3 * 118.0**2
    assert polygons_module.spatial_groups([], 64) == []
    with pytest.raises(GraphsimInputError, match="size"):
        polygons_module.spatial_groups(rings, 0)


def test_contains_on_a_city_sized_query_stays_within_tens_of_mib():
    """A city's drivable area (thousands of polygons) against its kerb probes (a million points) once
    needed a (points, polygons) table of tens of GiB; the traced peak now stays below 64 MiB."""
    import tracemalloc

    rng = np.random.default_rng(4)
    square = np.array([(0.0, 0.0), (8.0, 0.0), (8.0, 8.0), (0.0, 8.0)])
    rings = [square + np.array([10.0 * i, 10.0 * j]) for i in range(40) for j in range(40)]
    index = PolygonIndex(rings)
    q = rng.uniform(-5.0, 405.0, (400_000, 2))
    tracemalloc.start()
    try:
        got = index.contains(q)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    want = ((q % 10.0) < 8.0).all(axis=1) & (q >= 0.0).all(axis=1) & (q < 400.0).all(axis=1)
    interior = (np.abs((q % 10.0) - 8.0) > 1e-6).all(axis=1) & (np.abs(q % 10.0) > 1e-6).all(axis=1)
    np.testing.assert_array_equal(got[interior], want[interior])
    assert peak < 64 * 2**20, f"peak {peak / 2**20:.0f} MiB"
