"""Lanelet2 maps to graphsim lane maps: hand-written OSM, the Lanelet2 library as the reference."""

from pathlib import Path

import numpy as np
import pytest

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.mcap_log import read_map
from graphsim.runtime.proto import pb
from graphsim.runtime.ros2.lanelet2 import MapOptions, Projection, local_cartesian, read_lanelet2, write_lanelet2
from tests.runtime.ros2.test_annotate import DEMO


def osm(nodes: dict[int, tuple[float, float]], ways: dict[int, list[int]], relations: list[str], local=True) -> str:
    out = ['<?xml version="1.0"?>', '<osm version="0.6">']
    for nid, (x, y) in nodes.items():
        tags = f'<tag k="local_x" v="{x}"/><tag k="local_y" v="{y}"/>' if local else ""
        out.append(f'<node id="{nid}" lat="0" lon="0">{tags}</node>')
    for wid, refs in ways.items():
        out.append(f'<way id="{wid}">' + "".join(f'<nd ref="{r}"/>' for r in refs) + "</way>")
    out += relations
    out.append("</osm>")
    return "\n".join(out)


def lanelet(rid: int, left: int, right: int, subtype: str = "road", centerline: int | None = None) -> str:
    c = f'<member type="way" ref="{centerline}" role="centerline"/>' if centerline else ""
    return (
        f'<relation id="{rid}"><member type="way" ref="{left}" role="left"/>'
        f'<member type="way" ref="{right}" role="right"/>{c}'
        f'<tag k="type" v="lanelet"/><tag k="subtype" v="{subtype}"/></relation>'
    )


def two_lanelets_and_a_crosswalk(tmp_path: Path) -> Path:
    # lanelet 100 along +x from 0 to 10 (left y=+2, right y=-2, the right way drawn backwards, 3 vs 2
    # points), lanelet 101 continuing to 20 through the shared end nodes, a crosswalk across 101
    nodes = {1: (0, 2), 2: (5, 2), 3: (10, 2), 4: (10, -2), 5: (0, -2), 6: (20, 2), 7: (20, -2)}
    nodes |= {8: (14, 3), 9: (14, -3), 10: (16, 3), 11: (16, -3)}
    ways = {11: [1, 2, 3], 12: [4, 5], 13: [3, 6], 14: [4, 7], 15: [9, 8], 16: [11, 10]}
    rels = [lanelet(100, 11, 12), lanelet(101, 13, 14), lanelet(102, 15, 16, "crosswalk")]
    path = tmp_path / "two.osm"
    path.write_text(osm(nodes, ways, rels))
    return path


def test_centrelines_widths_successors_crosswalks_and_road_area(tmp_path):
    m = read_lanelet2(two_lanelets_and_a_crosswalk(tmp_path))
    assert [lane.id for lane in m.lanes] == ["100", "101"]
    a, b = m.lanes
    assert [(p.x, p.y) for p in a.centerline] == [(0, 0), (5, 0), (10, 0)]  # right bound reversed, resampled
    assert a.width == pytest.approx(4.0) and b.width == pytest.approx(4.0)
    assert list(a.successors) == ["101"] and list(b.predecessors) == ["100"] and not b.successors
    (cw,) = m.crosswalks
    assert cw.id == "102" and [(p.x, p.y) for p in cw.points] == [(14, -3), (14, 3), (16, 3), (16, -3)]
    # no road area in the map: one polygon per vehicle lanelet
    assert [p.id for p in m.drivable_areas] == ["100", "101"]
    assert len(m.drivable_areas[0].points) == 5


def test_explicit_centerline_and_road_areas_are_used(tmp_path):
    nodes = {1: (0, 2), 2: (10, 2), 3: (0, -2), 4: (10, -2), 5: (0, 0.5), 6: (10, 0.5), 7: (-1, -3), 8: (11, -3)}
    nodes |= {9: (11, 3), 10: (-1, 3)}
    ways = {11: [1, 2], 12: [3, 4], 13: [6, 5], 14: [7, 8, 9, 10, 7]}
    area = (
        '<relation id="200"><member type="way" ref="14" role="outer"/>'
        '<tag k="type" v="multipolygon"/><tag k="subtype" v="road"/></relation>'
    )
    path = tmp_path / "c.osm"
    path.write_text(osm(nodes, ways, [lanelet(100, 11, 12, centerline=13), area]))
    m = read_lanelet2(path)
    assert [(p.x, p.y) for p in m.lanes[0].centerline] == [(0, 0.5), (10, 0.5)]  # reversed into travel direction
    assert [p.id for p in m.drivable_areas] == ["200"] and len(m.drivable_areas[0].points) == 4


def test_lat_lon_maps_project_like_the_lanelet2_library(tmp_path):
    import lanelet2
    from lanelet2.io import Origin
    from lanelet2.projection import LocalCartesianProjector

    lane_map = read_map(DEMO)
    path = write_lanelet2(lane_map, tmp_path / "demo.osm", origin=(48.99, 8.43))
    ours = read_lanelet2(
        path, MapOptions(projection=Projection.LOCAL_CARTESIAN, origin_lat_deg=48.99, origin_lon_deg=8.43)
    )
    local = read_lanelet2(path)  # the local_x / local_y tags
    reference = lanelet2.io.load(str(path), LocalCartesianProjector(Origin(48.99, 8.43)))
    ref_lanelets = {str(ll.id): ll for ll in reference.laneletLayer}
    assert {lane.id for lane in ours.lanes} | {c.id for c in ours.crosswalks} == set(ref_lanelets)
    assert {ll.attributes["subtype"] for ll in ref_lanelets.values()} == {"road", "crosswalk"}
    # every node: the library's projection of its lat / lon is ours, and both are its local_x / local_y
    import xml.etree.ElementTree as ET

    latlon = {int(n.get("id")): (float(n.get("lat")), float(n.get("lon"))) for n in ET.parse(path).iter("node")}
    points = list(reference.pointLayer)
    lat, lon = np.array([latlon[p.id] for p in points]).T
    ref_xy = np.array([(p.x, p.y) for p in points])
    assert local_cartesian(lat, lon, (48.99, 8.43, 0.0)) == pytest.approx(ref_xy, abs=1e-6)
    tagged = np.array([(float(p.attributes["local_x"]), float(p.attributes["local_y"])) for p in points])
    assert ref_xy == pytest.approx(tagged, abs=1e-6)
    for lane, from_tags in zip(ours.lanes, local.lanes, strict=True):
        assert np.array([(p.x, p.y) for p in lane.centerline]) == pytest.approx(
            np.array([(p.x, p.y) for p in from_tags.centerline]), abs=1e-6
        )
    # and the demo map's geometry survives the round trip through the .osm
    for a, b in zip(lane_map.lanes, local.lanes, strict=True):
        assert np.array([(p.x, p.y) for p in a.centerline]) == pytest.approx(
            np.array([(p.x, p.y) for p in b.centerline]), abs=1e-9
        )
        assert a.width == pytest.approx(b.width, abs=1e-9)


def test_local_cartesian_origin_maps_to_zero_and_north_is_up():
    xy = local_cartesian(np.array([10.0, 10.001, 10.0]), np.array([20.0, 20.0, 20.001]), (10.0, 20.0, 0.0))
    assert xy[0] == pytest.approx([0, 0], abs=1e-9)
    assert xy[1][0] == pytest.approx(0, abs=1e-6) and xy[1][1] == pytest.approx(110.6, abs=0.5)
    assert xy[2][1] == pytest.approx(0, abs=0.01) and xy[2][0] == pytest.approx(109.6, abs=0.5)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("<osm><node id='1'", "not an OSM XML file"),
        ("<osm></osm>", "no <node> elements"),
        (osm({1: (0, 0)}, {}, []), "no vehicle lanelet"),
        (
            osm({1: (0, 0), 2: (1, 0)}, {11: [1, 2]}, [lanelet(100, 11, 12)]),
            r"relation 100 \(lanelet\) right bound: refers to way 12",
        ),
        (osm({1: (0, 0), 2: (1, 0)}, {11: [1, 2], 12: [1, 3]}, [lanelet(100, 11, 12)]), "way 12 refers to node 3"),
        (osm({1: (0, 0), 2: (1, 0)}, {11: [1, 2], 12: [1]}, [lanelet(100, 11, 12)]), "way 12 has 1 node"),
        (osm({1: (0, 0)}, {}, [], local=False), "give the map origin"),
        (
            osm({1: (0, 0)}, {}, ['<relation id="5"><tag k="type" v="lanelet"/></relation>']),
            "relation 5 .* needs a 'left'",
        ),
    ],
)
def test_bad_maps_name_the_element(tmp_path, text, match):
    path = tmp_path / "bad.osm"
    path.write_text(text)
    with pytest.raises(GraphsimInputError, match=match):
        read_lanelet2(path)


def test_missing_file_is_an_input_error(tmp_path):
    with pytest.raises(GraphsimInputError, match="cannot open map"):
        read_lanelet2(tmp_path / "nope.osm")


def _node_xml(nid: int, x: str, y: str) -> str:
    zero = "0.000000000000"
    return f'<node id="{nid}" lat="{zero}" lon="{zero}"><tag k="local_x" v="{x}" /><tag k="local_y" v="{y}" /></node>'


def _way_xml(wid: int, refs: list[int], **tags: str) -> str:
    nds = "".join(f'<nd ref="{r}" />' for r in refs)
    return f'<way id="{wid}">{nds}' + "".join(f'<tag k="{k}" v="{v}" />' for k, v in tags.items()) + "</way>"


def _relation_xml(rid: int, members: list[tuple[str, int]], **tags: str) -> str:
    refs = "".join(f'<member type="way" ref="{ref}" role="{role}" />' for role, ref in members)
    return f'<relation id="{rid}">{refs}' + "".join(f'<tag k="{k}" v="{v}" />' for k, v in tags.items()) + "</relation>"


def test_written_osm_is_exactly_the_documented_layout(tmp_path):
    """Two joined lanes, a crosswalk, an area: every id, node, reference and tag of the file, in order."""
    lane_map = pb.LaneMap(
        lanes=[
            pb.Lane(id="a", centerline=[pb.Point2(x=0, y=0), pb.Point2(x=5, y=0), pb.Point2(x=10, y=0)], width=4),
            pb.Lane(id="b", centerline=[pb.Point2(x=10, y=0), pb.Point2(x=20, y=0)], width=4),
        ],
        crosswalks=[
            pb.Polygon(id="c", points=[pb.Point2(x=x, y=y) for x, y in ((12, -3), (12, 3), (14, 3), (14, -3))])
        ],
        drivable_areas=[pb.Polygon(id="d", points=[pb.Point2(x=x, y=y) for x, y in ((0, -5), (20, -5), (20, 5))])],
    )
    road = {"type": "lanelet", "subtype": "road", "location": "urban"}
    line = {"type": "line_thin"}
    # lane a: left bound nodes 1-3, right 4-6 (ends shared with b, which only adds its far ends 10, 11)
    nodes = [(1, "0.0", "2.0"), (2, "5.0", "2.0"), (3, "10.0", "2.0"), (4, "0.0", "-2.0"), (5, "5.0", "-2.0")]
    nodes += [(6, "10.0", "-2.0"), (10, "20.0", "2.0"), (11, "20.0", "-2.0")]
    nodes += [(15, "12.0", "-3.0"), (16, "12.0", "3.0"), (18, "14.0", "-3.0"), (19, "14.0", "3.0")]
    nodes += [(22, "0.0", "-5.0"), (23, "20.0", "-5.0"), (24, "20.0", "5.0")]
    rest = [
        _way_xml(7, [1, 2, 3], **line), _way_xml(8, [4, 5, 6], **line),
        _relation_xml(9, [("left", 7), ("right", 8)], **road),
        _way_xml(12, [3, 10], **line), _way_xml(13, [6, 11], **line),
        _relation_xml(14, [("left", 12), ("right", 13)], **road),
        _way_xml(17, [15, 16], **line), _way_xml(20, [18, 19], **line),
        _relation_xml(21, [("left", 17), ("right", 20)], type="lanelet", subtype="crosswalk"),
        _way_xml(25, [22, 23, 24, 22]), _relation_xml(26, [("outer", 25)], type="multipolygon", subtype="road"),
    ]  # fmt: skip
    expected = (
        "<?xml version='1.0' encoding='utf-8'?>\n"
        '<osm version="0.6" generator="graphsim">'
        + "".join(_node_xml(*n) for n in sorted(nodes))
        + "".join(rest)
        + "</osm>"
    )
    path = write_lanelet2(lane_map, tmp_path / "nested" / "m.osm")
    assert path.read_text(encoding="utf-8") == expected
    # and it reads back as the same lanes, joined
    back = read_lanelet2(path)
    assert [[(p.x, p.y) for p in lane.centerline] for lane in back.lanes] == [
        [(0, 0), (5, 0), (10, 0)],
        [(10, 0), (20, 0)],
    ]
    assert list(back.lanes[0].successors) == [back.lanes[1].id]
