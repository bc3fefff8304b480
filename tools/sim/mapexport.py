"""SUMO network → ``pb.LaneMap``: lanes in traffic direction, drivable areas, signalised crosswalks.

Exported: every carriageway lane (normal edges) and every internal lane of a vehicle connection
(the lane connectors through junctions), with widths and successor / predecessor lanes; one
drivable-area polygon per carriageway edge and per junction; one crosswalk polygon per crossing
of a *signalised* junction. Left out on purpose: sidewalks, bike lanes, walking areas and
unsignalised crossings, so a pedestrian's position alone does not give its label away (the
generated scenes also export from the unsplit map network, see ``network``).

Degenerate geometry (common in imported networks: SUMO gives dead-end junctions a two-point
outline) is repaired or dropped and counted (:class:`MapGeometryCounts`): repeated points are
removed; lanes with fewer than 2 distinct points (zero length) and polygons with fewer than 3
distinct points or zero area are dropped; a self-intersecting junction outline is replaced by
its convex hull, a self-intersecting edge outline (a sharp bend) by one quadrilateral per
centreline segment.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from graphsim.runtime.lanes.degenerate import distinct_points, lane_defect, polygon_defect
from graphsim.runtime.proto import pb
from graphsim.tools.sim.sumonet import LaneKind, SumoNet

MAP_FRAME_ID = "map"
_LANE_KINDS = (LaneKind.CARRIAGEWAY, LaneKind.JUNCTION_CARRIAGEWAY)


def offset_polyline(shape_m: np.ndarray, offset_m: float) -> np.ndarray:
    """Shift a polyline sideways (positive: to the left of its direction).

    Args:
        shape_m: (K, 2) polyline, K >= 2, m.
        offset_m: Lateral offset, m.

    Returns:
        (K, 2) shifted polyline; vertex normals average the adjacent segments' normals.
    """
    d = np.diff(shape_m, axis=0)
    seg_len = np.linalg.norm(d, axis=1, keepdims=True)
    d = d / np.where(seg_len > 0, seg_len, 1.0)
    seg_normal = np.stack([-d[:, 1], d[:, 0]], axis=1)
    normal = np.empty_like(shape_m)
    normal[0], normal[-1] = seg_normal[0], seg_normal[-1]
    if len(shape_m) > 2:
        mid = seg_normal[:-1] + seg_normal[1:]
        normal[1:-1] = mid / np.maximum(np.linalg.norm(mid, axis=1, keepdims=True), 1e-9)
    return shape_m + offset_m * normal


@dataclass
class MapGeometryCounts:
    """What the export dropped and repaired (a scene's ``map_geometry`` in the manifest).

    Attributes:
        dropped_lanes: Zero-length lanes (fewer than 2 distinct points) left out.
        dropped_polygons: Polygons with fewer than 3 distinct points or zero area left out.
        repaired_polygons: Self-intersecting outlines replaced (convex hull, per-segment quads).
        removed_points: Repeated consecutive points removed.
    """

    dropped_lanes: int = 0
    dropped_polygons: int = 0
    repaired_polygons: int = 0
    removed_points: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counts as plain JSON values."""
        return asdict(self)


def _segments_cross(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Whether segments a–b and c–d ((M, 2) each) properly intersect (touching ends excluded)."""

    def orient(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        return np.sign((q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0]))

    return (orient(a, b, c) * orient(a, b, d) < 0) & (orient(c, d, a) * orient(c, d, b) < 0)


def self_intersects(ring_m: np.ndarray) -> bool:
    """Whether an (n, 2) ring (not closed) has two non-adjacent edges that cross."""
    n = len(ring_m)
    if n < 4:
        return False
    i, j = np.triu_indices(n, k=2)
    keep = ~((i == 0) & (j == n - 1))  # the first and last edges share a vertex
    i, j = i[keep], j[keep]
    nxt = np.roll(ring_m, -1, axis=0)
    return bool(_segments_cross(ring_m[i], nxt[i], ring_m[j], nxt[j]).any())


def _cross(u: np.ndarray, v: np.ndarray) -> float:
    return float(u[0] * v[1] - u[1] * v[0])


def convex_hull(points_m: np.ndarray) -> np.ndarray:
    """(h, 2) counter-clockwise convex hull of (n, 2) points (Andrew's monotone chain)."""
    pts = np.unique(points_m, axis=0)
    if len(pts) < 3:
        return pts

    def half(seq: np.ndarray) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for p in seq:
            while len(out) >= 2 and _cross(out[-1] - out[-2], p - out[-2]) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def _points(shape_m: np.ndarray) -> list[pb.Point2]:
    return [pb.Point2(x=round(float(x), 3), y=round(float(y), 3)) for x, y in shape_m]


def _rounded_distinct(shape_m: np.ndarray, closed: bool, counts: MapGeometryCounts) -> np.ndarray:
    """Points as written (mm) without repeats; counts the removed ones."""
    rounded = np.round(shape_m, 3)
    out = distinct_points(rounded, closed=closed)
    counts.removed_points += len(rounded) - len(out)
    return out


def _clean_polygons(
    polygon_id: str, ring_m: np.ndarray, counts: MapGeometryCounts, segment_quads: np.ndarray | None = None
) -> list[pb.Polygon]:
    """The polygons written for one outline: as is, repaired, or none (dropped), counted.

    Args:
        polygon_id: Its id (repaired per-segment quads get ``#k`` suffixes).
        ring_m: (n, 2) outline, m.
        counts: Updated.
        segment_quads: (S, 4, 2) per-segment quadrilaterals replacing a self-intersecting outline
            (``None``: its convex hull replaces it).
    """
    ring = _rounded_distinct(ring_m, True, counts)
    if polygon_defect(ring) is not None:
        counts.dropped_polygons += 1
        return []
    if not self_intersects(ring):
        return [pb.Polygon(id=polygon_id, points=_points(ring))]
    counts.repaired_polygons += 1
    if segment_quads is None:
        return [pb.Polygon(id=polygon_id, points=_points(convex_hull(ring)))]
    out = []
    for k, quad in enumerate(segment_quads):
        q = distinct_points(np.round(quad, 3), closed=True)
        if polygon_defect(q) is None and not self_intersects(q):
            out.append(pb.Polygon(id=f"{polygon_id}#{k}", points=_points(q)))
    return out


def _edge_sides(net: SumoNet, lane_ids: list[str]) -> tuple[np.ndarray, np.ndarray] | None:
    """(K, 2) right and left borders of an edge's carriageway lanes (lowest index is rightmost in
    SUMO), or ``None`` when a lane has zero length."""
    right = net.lanes[lane_ids[0]]
    left = net.lanes[lane_ids[-1]]
    r_shape, l_shape = distinct_points(right.shape_m), distinct_points(left.shape_m)
    if len(r_shape) < 2 or len(l_shape) < 2:
        return None
    return offset_polyline(r_shape, -right.width_m / 2), offset_polyline(l_shape, left.width_m / 2)


def _side_quads(right_m: np.ndarray, left_m: np.ndarray) -> np.ndarray | None:
    """(K - 1, 4, 2) per-segment quadrilaterals between two borders of equal length K, else ``None``."""
    if len(right_m) != len(left_m):
        return None
    return np.stack([right_m[:-1], right_m[1:], left_m[1:], left_m[:-1]], axis=1)


def export_lane_map(net: SumoNet) -> pb.LaneMap:
    """Export a parsed network's lane map (deterministic: everything sorted by id)."""
    return export_lane_map_counted(net)[0]


def export_lane_map_counted(net: SumoNet) -> tuple[pb.LaneMap, MapGeometryCounts]:
    """Export a parsed network's lane map, and what degenerate geometry was dropped or repaired."""
    counts = MapGeometryCounts()
    shapes: dict[str, np.ndarray] = {}
    for lid, ln in net.lanes.items():
        if ln.kind not in _LANE_KINDS:
            continue
        shape = _rounded_distinct(ln.shape_m, False, counts)
        if lane_defect(shape) is not None:
            counts.dropped_lanes += 1
            continue
        shapes[lid] = shape
    lane_ids = sorted(shapes)
    exported = set(lane_ids)
    successors: dict[str, set[str]] = {lid: set() for lid in lane_ids}
    predecessors: dict[str, set[str]] = {lid: set() for lid in lane_ids}
    for c in net.connections:
        nxt = c.via or c.to_lane
        if c.from_lane in exported and nxt in exported:
            successors[c.from_lane].add(nxt)
            predecessors[nxt].add(c.from_lane)
    lane_map = pb.LaneMap(frame_id=MAP_FRAME_ID)
    for lid in lane_ids:
        ln = net.lanes[lid]
        lane_map.lanes.append(
            pb.Lane(
                id=lid,
                centerline=_points(shapes[lid]),
                width=ln.width_m,
                successors=sorted(successors[lid]),
                predecessors=sorted(predecessors[lid]),
            )
        )
    for edge_id in sorted(net.edges):
        edge = net.edges[edge_id]
        if edge.function != "normal":
            continue
        road = [lid for lid in edge.lane_ids if net.lanes[lid].kind == LaneKind.CARRIAGEWAY]
        if not road:
            continue
        sides = _edge_sides(net, road)
        if sides is None:
            counts.dropped_polygons += 1
            continue
        right, left = sides
        outline = np.concatenate([right, left[::-1]])
        lane_map.drivable_areas.extend(_clean_polygons(f"edge:{edge_id}", outline, counts, _side_quads(right, left)))
    junction_lanes = {net.lanes[lid].edge_id[1:].rsplit("_", 1)[0] for lid in lane_ids if lid.startswith(":")}
    for jid in sorted(net.junctions):
        j = net.junctions[jid]
        if jid in junction_lanes:
            lane_map.drivable_areas.extend(_clean_polygons(f"junction:{jid}", j.shape_m, counts))
    for edge_id in sorted(net.edges):
        edge = net.edges[edge_id]
        if edge.function != "crossing":
            continue
        junction = net.junctions.get(net.crossing_junction(edge_id))
        if junction is None or junction.junction_type != "traffic_light":
            continue
        for lid in edge.lane_ids:
            ln = net.lanes[lid]
            shape = distinct_points(ln.shape_m)
            if len(shape) < 2:
                counts.dropped_polygons += 1
                continue
            right, left = offset_polyline(shape, -ln.width_m / 2), offset_polyline(shape, ln.width_m / 2)
            ring = np.concatenate([right, left[::-1]])
            lane_map.crosswalks.extend(_clean_polygons(f"crossing:{lid}", ring, counts, _side_quads(right, left)))
    return lane_map, counts
