"""Lanelet2 maps (``.osm``) to ``graphsim.v1.LaneMap``, with the standard library's XML parser.

The Lanelet2 OSM format: ``node`` elements are points, ``way`` elements line strings (``nd``
references), ``relation`` elements with ``type=lanelet`` lanelets (a ``left`` and a ``right`` bound
way, optionally a ``centerline`` way as Autoware writes). What graphsim takes:

- **lanes**: lanelets whose ``subtype`` is a vehicle one (:data:`VEHICLE_SUBTYPES`; no subtype
  counts as ``road``). The direction of travel is the left bound's; a right bound drawn the other
  way is reversed. The centreline is the ``centerline`` way when there is one, else the midpoints
  of the two bounds: point by point when they have as many points, else of both resampled to the
  larger count at equal fractions of their length. The width is the mean distance between the
  paired bound points. ``successors`` / ``predecessors``: lanelets whose bounds start where this
  one's end (the same two nodes, or points within ``join_tolerance_m``).
- **crosswalks**: lanelets with ``subtype=crosswalk``, as the polygon left bound + reversed right bound.
- **drivable areas**: ``multipolygon`` relations and closed ways tagged ``area=yes`` whose
  ``subtype`` is ``road`` / ``parking`` / ``freespace``, and Autoware's ``intersection_area``
  polygons. A map with none of these gets one polygon per vehicle lanelet.

Coordinates: Autoware writes metric ``local_x`` / ``local_y`` tags on every node (its MGRS or
local projector); they are used when every node of the map has them (``Projection.LOCAL_XY``).
Otherwise ``lat`` / ``lon`` are projected onto the plane tangent to the WGS-84 ellipsoid at an
origin (east, north in m: Lanelet2's ``LocalCartesianProjector``), ``Projection.LOCAL_CARTESIAN``.
"""

from __future__ import annotations

import enum
import itertools
import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.proto import pb

VEHICLE_SUBTYPES = frozenset({"road", "highway", "play_street", "bus_lane", "emergency_lane", "road_shoulder"})
AREA_SUBTYPES = frozenset({"road", "parking", "freespace"})

# WGS-84
_A_M = 6378137.0
_F = 1 / 298.257223563
_E2 = _F * (2 - _F)


class Projection(enum.Enum):
    """How node coordinates become metres."""

    AUTO = "auto"  # local_x / local_y when every node has them, else local_cartesian
    LOCAL_XY = "local_xy"  # Autoware's local_x / local_y tags
    LOCAL_CARTESIAN = "local_cartesian"  # lat / lon on the tangent plane at the origin


@dataclass(frozen=True)
class MapOptions:
    """How to read a Lanelet2 map.

    Attributes:
        projection: :class:`Projection`.
        origin_lat_deg: Origin latitude of ``LOCAL_CARTESIAN``, degrees.
        origin_lon_deg: Origin longitude, degrees.
        origin_alt_m: Origin ellipsoidal height, m.
        join_tolerance_m: Bound ends closer than this join lanelets as successors.
        frame_id: ``frame_id`` of the lane map (the tracks' frame).
    """

    projection: Projection = Projection.AUTO
    origin_lat_deg: float | None = None
    origin_lon_deg: float | None = None
    origin_alt_m: float = 0.0
    join_tolerance_m: float = 0.05
    frame_id: str = "map"

    def __post_init__(self) -> None:
        if (self.origin_lat_deg is None) != (self.origin_lon_deg is None):
            raise GraphsimInputError("a map origin needs both latitude and longitude")
        if self.origin_lat_deg is not None and not (
            -90 <= self.origin_lat_deg <= 90 and -180 <= self.origin_lon_deg <= 180
        ):
            raise GraphsimInputError(f"map origin ({self.origin_lat_deg}, {self.origin_lon_deg}) is not a lat / lon")
        if not self.join_tolerance_m >= 0:
            raise GraphsimInputError(f"join_tolerance_m must be >= 0, got {self.join_tolerance_m}")


def _ecef(lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray) -> np.ndarray:
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    n = _A_M / np.sqrt(1 - _E2 * np.sin(lat) ** 2)
    return np.stack(
        [
            (n + alt_m) * np.cos(lat) * np.cos(lon),
            (n + alt_m) * np.cos(lat) * np.sin(lon),
            (n * (1 - _E2) + alt_m) * np.sin(lat),
        ],
        axis=-1,
    )


def local_cartesian(
    lat_deg: np.ndarray, lon_deg: np.ndarray, origin: tuple[float, float, float], alt_m: np.ndarray | None = None
) -> np.ndarray:
    """(N,) lat / lon (degrees) → (N, 2) east / north (m) on the tangent plane at ``origin`` (lat, lon, alt)."""
    lat_deg = np.asarray(lat_deg, dtype=np.float64)
    lon_deg = np.asarray(lon_deg, dtype=np.float64)
    alt_m = np.zeros_like(lat_deg) if alt_m is None else np.asarray(alt_m, dtype=np.float64)
    o_lat, o_lon, o_alt = origin
    d = _ecef(lat_deg, lon_deg, alt_m) - _ecef(np.array(o_lat), np.array(o_lon), np.array(o_alt))
    lat0, lon0 = math.radians(o_lat), math.radians(o_lon)
    east = -math.sin(lon0) * d[:, 0] + math.cos(lon0) * d[:, 1]
    north = (
        -math.sin(lat0) * math.cos(lon0) * d[:, 0]
        - math.sin(lat0) * math.sin(lon0) * d[:, 1]
        + math.cos(lat0) * d[:, 2]
    )
    return np.stack([east, north], axis=1)


def _tags(element: ET.Element) -> dict[str, str]:
    return {t.get("k", ""): t.get("v", "") for t in element.iter("tag")}


def _resample(line: np.ndarray, count: int) -> np.ndarray:
    """(K, 2) polyline → (count, 2) points at equal fractions of its length."""
    seg = np.hypot(*np.diff(line, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] == 0:
        return np.repeat(line[:1], count, axis=0)
    u = np.linspace(0.0, s[-1], count)
    return np.stack([np.interp(u, s, line[:, 0]), np.interp(u, s, line[:, 1])], axis=1)


@dataclass(frozen=True)
class _Lanelet:
    id: str
    subtype: str
    left: np.ndarray  # (K, 2)
    right: np.ndarray  # (K', 2), same direction as left
    left_ends: tuple[str, str]  # node ids
    right_ends: tuple[str, str]
    centerline: np.ndarray | None


def _points(xy: dict[str, np.ndarray], way_nodes: dict[str, list[str]], way: str, where: str) -> np.ndarray:
    nodes = way_nodes.get(way)
    if nodes is None:
        raise GraphsimInputError(f"{where}: refers to way {way}, which the map does not have")
    missing = [n for n in nodes if n not in xy]
    if missing:
        raise GraphsimInputError(f"{where}: way {way} refers to node {missing[0]}, which the map does not have")
    if len(nodes) < 2:
        raise GraphsimInputError(f"{where}: way {way} has {len(nodes)} node(s); a bound needs at least 2")
    return np.array([xy[n] for n in nodes], dtype=np.float64)


def _node_xy(root: ET.Element, path: Path, options: MapOptions) -> dict[str, np.ndarray]:
    nodes = root.findall("node")
    if not nodes:
        raise GraphsimInputError(f"{path}: no <node> elements; not a Lanelet2 map")
    projection = options.projection
    tagged = [_tags(n) for n in nodes]
    has_local = all("local_x" in t and "local_y" in t for t in tagged)
    if projection is Projection.AUTO:
        projection = Projection.LOCAL_XY if has_local else Projection.LOCAL_CARTESIAN
    ids = [n.get("id", "") for n in nodes]
    try:
        if projection is Projection.LOCAL_XY:
            if not has_local:
                bad = next(i for i, t in zip(ids, tagged, strict=True) if "local_x" not in t or "local_y" not in t)
                raise GraphsimInputError(f"{path}: node {bad} has no local_x / local_y tag (projection local_xy)")
            xy = np.array([(float(t["local_x"]), float(t["local_y"])) for t in tagged])
        else:
            if options.origin_lat_deg is None:
                raise GraphsimInputError(
                    f"{path}: nodes have no local_x / local_y tags; give the map origin (lat, lon) to project lat / lon"
                )
            lat = np.array([float(n.get("lat", "nan")) for n in nodes])
            lon = np.array([float(n.get("lon", "nan")) for n in nodes])
            xy = local_cartesian(lat, lon, (options.origin_lat_deg, options.origin_lon_deg, options.origin_alt_m))
    except GraphsimInputError:
        raise
    except ValueError as exc:
        raise GraphsimInputError(f"{path}: a node coordinate is not a number: {exc}") from exc
    bad = np.flatnonzero(~np.isfinite(xy).all(axis=1))
    if bad.size:
        raise GraphsimInputError(
            f"{path}: node {ids[bad[0]]} has no finite coordinates (projection {projection.value})"
        )
    return dict(zip(ids, xy, strict=True))


def _polygon(pid: str, ring: np.ndarray) -> pb.Polygon:
    if len(ring) > 1 and np.allclose(ring[0], ring[-1]):
        ring = ring[:-1]
    return pb.Polygon(id=pid, points=[pb.Point2(x=float(x), y=float(y)) for x, y in ring])


def read_lanelet2(path: str | Path, options: MapOptions | None = None) -> pb.LaneMap:
    """Read a Lanelet2 ``.osm`` map as a lane map (rules in the module docstring).

    Raises:
        GraphsimInputError: Unreadable or not XML, no vehicle lanelet, or an element that refers
            to a missing way / node or has too few points; the message names the element.
    """
    options = options or MapOptions()
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except OSError as exc:
        raise GraphsimInputError(f"{path}: cannot open map ({exc.strerror})") from exc
    except ET.ParseError as exc:
        raise GraphsimInputError(f"{path}: not an OSM XML file: {exc}") from exc
    xy = _node_xy(root, path, options)
    ways = root.findall("way")
    way_nodes = {w.get("id", ""): [nd.get("ref", "") for nd in w.findall("nd")] for w in ways}
    lanelets: list[_Lanelet] = []
    areas: list[pb.Polygon] = []
    for rel in root.findall("relation"):
        tags = _tags(rel)
        rid = rel.get("id", "")
        where = f"{path}: relation {rid}"
        members = {}
        for m in rel.findall("member"):
            if m.get("type") == "way":
                members.setdefault(m.get("role", ""), []).append(m.get("ref", ""))
        if tags.get("type") == "lanelet":
            if "left" not in members or "right" not in members:
                raise GraphsimInputError(f"{where} (lanelet): needs a 'left' and a 'right' way member")
            lw, rw = members["left"][0], members["right"][0]
            left = _points(xy, way_nodes, lw, f"{where} (lanelet) left bound")
            right = _points(xy, way_nodes, rw, f"{where} (lanelet) right bound")
            l_ends = (way_nodes[lw][0], way_nodes[lw][-1])
            r_ends = (way_nodes[rw][0], way_nodes[rw][-1])
            if np.hypot(*(right[0] - left[0])) + np.hypot(*(right[-1] - left[-1])) > np.hypot(
                *(right[-1] - left[0])
            ) + np.hypot(*(right[0] - left[-1])):
                right, r_ends = right[::-1].copy(), (r_ends[1], r_ends[0])
            centre = None
            if "centerline" in members:
                centre = _points(xy, way_nodes, members["centerline"][0], f"{where} (lanelet) centerline")
                if np.dot(centre[-1] - centre[0], left[-1] - left[0]) < 0:
                    centre = centre[::-1].copy()
            lanelets.append(_Lanelet(rid, tags.get("subtype", "road"), left, right, l_ends, r_ends, centre))
        elif tags.get("type") == "multipolygon" and tags.get("subtype") in AREA_SUBTYPES:
            for k, way in enumerate(members.get("outer", [])):
                ring = _points(xy, way_nodes, way, f"{where} (multipolygon) outer")
                areas.append(_polygon(f"{rid}:{k}" if k else rid, ring))
    for w in ways:
        tags = _tags(w)
        wid = w.get("id", "")
        is_area = tags.get("area") == "yes" and tags.get("subtype") in AREA_SUBTYPES
        if is_area or tags.get("type") == "intersection_area":
            ring = _points(xy, way_nodes, wid, f"{path}: way {wid} (area)")
            if len(ring) >= 3:
                areas.append(_polygon(wid, ring))
    vehicle = [ll for ll in lanelets if ll.subtype in VEHICLE_SUBTYPES]
    if not vehicle:
        raise GraphsimInputError(
            f"{path}: no vehicle lanelet (relation type=lanelet with subtype in {sorted(VEHICLE_SUBTYPES)}); "
            f"found {len(lanelets)} lanelet(s) of other subtypes"
        )
    lane_map = pb.LaneMap(frame_id=options.frame_id)
    for ll in vehicle:
        lane_map.lanes.append(_lane(ll))
    _link(lane_map, vehicle, options.join_tolerance_m)
    for ll in lanelets:
        if ll.subtype == "crosswalk":
            lane_map.crosswalks.append(_polygon(ll.id, np.concatenate([ll.left, ll.right[::-1]])))
    if areas:
        lane_map.drivable_areas.extend(areas)
    else:
        for ll in vehicle:
            lane_map.drivable_areas.append(_polygon(ll.id, np.concatenate([ll.left, ll.right[::-1]])))
    return lane_map


def _lane(ll: _Lanelet) -> pb.Lane:
    if len(ll.left) == len(ll.right):
        left, right = ll.left, ll.right
    else:
        count = max(len(ll.left), len(ll.right))
        left, right = _resample(ll.left, count), _resample(ll.right, count)
    centre = (left + right) / 2 if ll.centerline is None else ll.centerline
    width = float(np.hypot(*(left - right).T).mean())
    return pb.Lane(id=ll.id, centerline=[pb.Point2(x=float(x), y=float(y)) for x, y in centre], width=width)


def _link(lane_map: pb.LaneMap, lanelets: Sequence[_Lanelet], tolerance_m: float) -> None:
    """Fill successors / predecessors: B follows A when B's bounds start where A's end."""
    by_start: dict[tuple[str, str], list[int]] = {}
    for j, b in enumerate(lanelets):
        by_start.setdefault((b.left_ends[0], b.right_ends[0]), []).append(j)
    starts = np.array([[*b.left[0], *b.right[0]] for b in lanelets])
    for i, a in enumerate(lanelets):
        found = set(by_start.get((a.left_ends[1], a.right_ends[1]), []))
        end = np.array([*a.left[-1], *a.right[-1]])
        near = np.flatnonzero(
            (np.hypot(*(starts[:, :2] - end[:2]).T) <= tolerance_m)
            & (np.hypot(*(starts[:, 2:] - end[2:]).T) <= tolerance_m)
        )
        found.update(int(j) for j in near)
        found.discard(i)
        for j in sorted(found):
            lane_map.lanes[i].successors.append(lanelets[j].id)
            lane_map.lanes[j].predecessors.append(a.id)


def _lane_bounds_m(centerline_xy_m: np.ndarray, width_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) left and right bounds, m: the centreline offset by half the width along each vertex's normal.

    A vertex's normal is that of its tangent: the mean direction of its two segments (the one
    segment at either end), so the offset of a bend is the same on both sides.
    """
    d = np.diff(centerline_xy_m, axis=0)
    d /= np.hypot(*d.T)[:, None]
    t = np.concatenate([d[:1], d[:-1] + d[1:], d[-1:]]) if len(d) > 1 else np.concatenate([d, d])
    t /= np.hypot(*t.T)[:, None]
    normal = np.stack([-t[:, 1], t[:, 0]], axis=1) * (width_m / 2)
    return centerline_xy_m + normal, centerline_xy_m - normal


def _tagged(element: ET.Element, tags: dict[str, str]) -> ET.Element:
    for k, v in tags.items():
        ET.SubElement(element, "tag", k=k, v=v)
    return element


def _way_element(way_id: int, node_ids: Sequence[int], tags: dict[str, str]) -> ET.Element:
    """``<way>``: its ``nd`` references in order, then its tags."""
    w = ET.Element("way", id=str(way_id))
    for n in node_ids:
        ET.SubElement(w, "nd", ref=str(n))
    return _tagged(w, tags)


def _relation_element(relation_id: int, members: Sequence[tuple[str, int]], tags: dict[str, str]) -> ET.Element:
    """``<relation>`` of (role, way id) members, then its tags."""
    r = ET.Element("relation", id=str(relation_id))
    for role, ref in members:
        ET.SubElement(r, "member", type="way", ref=str(ref), role=role)
    return _tagged(r, tags)


def _node_element(node_id: int, x_m: float, y_m: float, lat_deg: float, lon_deg: float) -> ET.Element:
    """``<node>`` with ``lat`` / ``lon`` to 12 places and exact ``local_x`` / ``local_y`` tags."""
    n = ET.Element("node", id=str(node_id), lat=f"{lat_deg:.12f}", lon=f"{lon_deg:.12f}")
    return _tagged(n, {"local_x": repr(float(x_m)), "local_y": repr(float(y_m))})


class _OsmParts:
    """Ids in the order the parts are made (nodes, ways and relations share one sequence from 1)."""

    def __init__(self) -> None:
        self._ids = itertools.count(1)
        self.nodes: list[tuple[int, float, float]] = []
        self.elements: list[ET.Element] = []  # ways and relations, in the order made
        self._ends: dict[tuple[float, float], int] = {}

    def node(self, x_m: float, y_m: float) -> int:
        nid = next(self._ids)
        self.nodes.append((nid, x_m, y_m))
        return nid

    def end_node(self, x_m: float, y_m: float) -> int:
        """A bound's end node, shared by every bound that ends at the same point (to 1e-9 m): lanes join."""
        key = (round(x_m, 9), round(y_m, 9))
        if key not in self._ends:
            self._ends[key] = self.node(x_m, y_m)
        return self._ends[key]

    def way(self, node_ids: Sequence[int], **tags: str) -> int:
        wid = next(self._ids)
        self.elements.append(_way_element(wid, node_ids, tags))
        return wid

    def relation(self, members: Sequence[tuple[str, int]], **tags: str) -> int:
        rid = next(self._ids)
        self.elements.append(_relation_element(rid, members, tags))
        return rid


def _add_lane(parts: _OsmParts, lane: pb.Lane) -> None:
    sides = []
    for pts in _lane_bounds_m(np.array([(p.x, p.y) for p in lane.centerline]), lane.width):
        sides.append([parts.end_node(*pts[0]), *(parts.node(*p) for p in pts[1:-1]), parts.end_node(*pts[-1])])
    left, right = parts.way(sides[0], type="line_thin"), parts.way(sides[1], type="line_thin")
    parts.relation([("left", left), ("right", right)], type="lanelet", subtype="road", location="urban")


def _add_crosswalk(parts: _OsmParts, crosswalk: pb.Polygon) -> None:
    p = [(q.x, q.y) for q in crosswalk.points]
    left = parts.way([parts.node(*p[0]), parts.node(*p[1])], type="line_thin")
    right = parts.way([parts.node(*p[-1]), parts.node(*p[-2])], type="line_thin")
    parts.relation([("left", left), ("right", right)], type="lanelet", subtype="crosswalk")


def _add_area(parts: _OsmParts, area: pb.Polygon) -> None:
    ring = [parts.node(q.x, q.y) for q in area.points]
    parts.relation([("outer", parts.way([*ring, ring[0]]))], type="multipolygon", subtype="road")


def _osm_document(parts: _OsmParts, origin: tuple[float, float] | None) -> ET.Element:
    """``<osm>``: every node first (lat / lon 0 without ``origin``), then the ways and relations."""
    if origin is not None:
        lat, lon = _inverse_local_cartesian(np.array([(x, y) for _, x, y in parts.nodes]), origin)
    else:
        lat = lon = np.zeros(len(parts.nodes))
    osm = ET.Element("osm", version="0.6", generator="graphsim")
    for k, (nid, x, y) in enumerate(parts.nodes):
        osm.append(_node_element(nid, x, y, lat[k], lon[k]))
    osm.extend(parts.elements)
    return osm


def write_lanelet2(lane_map: pb.LaneMap, path: str | Path, origin: tuple[float, float] | None = None) -> Path:
    """Write a lane map as a Lanelet2 ``.osm`` map (the inverse of :func:`read_lanelet2` for maps of
    straight-offset bounds; for examples and tests).

    Each lane becomes a ``road`` lanelet whose bounds are its centreline offset by half its width
    (along each vertex's averaged normal), each crosswalk a ``crosswalk`` lanelet of its first two
    and last two points, each drivable area a ``multipolygon`` ``road`` area. Nodes carry
    ``local_x`` / ``local_y``; ``lat`` / ``lon`` are 0 unless ``origin`` (lat, lon) is given, then
    they are the inverse of the tangent-plane projection (to 1e-9 degrees).
    """
    path = Path(path)
    parts = _OsmParts()
    for lane in lane_map.lanes:
        _add_lane(parts, lane)
    for cw in lane_map.crosswalks:
        _add_crosswalk(parts, cw)
    for area in lane_map.drivable_areas:
        _add_area(parts, area)
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(_osm_document(parts, origin)).write(path, encoding="utf-8", xml_declaration=True)
    return path


def _inverse_local_cartesian(xy: np.ndarray, origin: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """East / north (m, on the tangent plane at height 0) → lat / lon, by Newton steps on the forward map."""
    o = (origin[0], origin[1], 0.0)
    lat = origin[0] + xy[:, 1] / 111_000.0
    lon = origin[1] + xy[:, 0] / (111_000.0 * math.cos(math.radians(origin[0])))
    for _ in range(8):
        h = 1e-6
        f = local_cartesian(lat, lon, o)
        f_lat = (local_cartesian(lat + h, lon, o) - f) / h
        f_lon = (local_cartesian(lat, lon + h, o) - f) / h
        r = xy - f
        det = f_lat[:, 0] * f_lon[:, 1] - f_lat[:, 1] * f_lon[:, 0]
        lat = lat + (r[:, 0] * f_lon[:, 1] - r[:, 1] * f_lon[:, 0]) / det
        lon = lon + (f_lat[:, 0] * r[:, 1] - f_lat[:, 1] * r[:, 0]) / det
    return lat, lon
