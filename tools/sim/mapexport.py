"""SUMO network → ``pb.LaneMap``: lanes in traffic direction, drivable areas, signalised crosswalks.

Exported: every carriageway lane (normal edges) and every internal lane of a vehicle connection
(the lane connectors through junctions), with widths and successor / predecessor lanes; one
drivable-area polygon per carriageway edge and per junction; one crosswalk polygon per crossing
of a *signalised* junction. Left out on purpose: sidewalks, bike lanes, walking areas and
unsignalised crossings, so a pedestrian's position alone does not give its label away (the
generated scenes also export from the unsplit map network, see ``network``).
"""

from __future__ import annotations

import numpy as np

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


def _points(shape_m: np.ndarray) -> list[pb.Point2]:
    return [pb.Point2(x=round(float(x), 3), y=round(float(y), 3)) for x, y in shape_m]


def _polygon(polygon_id: str, ring_m: np.ndarray) -> pb.Polygon:
    if len(ring_m) > 1 and np.allclose(ring_m[0], ring_m[-1]):
        ring_m = ring_m[:-1]  # the wire format's rings are not closed
    return pb.Polygon(id=polygon_id, points=_points(ring_m))


def _edge_outline(net: SumoNet, lane_ids: list[str]) -> np.ndarray:
    """(K, 2) outline of an edge's carriageway lanes (lowest index is rightmost in SUMO)."""
    right = net.lanes[lane_ids[0]]
    left = net.lanes[lane_ids[-1]]
    right_side = offset_polyline(right.shape_m, -right.width_m / 2)
    left_side = offset_polyline(left.shape_m, left.width_m / 2)
    return np.concatenate([right_side, left_side[::-1]])


def export_lane_map(net: SumoNet) -> pb.LaneMap:
    """Export a parsed network's lane map (deterministic: everything sorted by id)."""
    lane_ids = sorted(lid for lid, ln in net.lanes.items() if ln.kind in _LANE_KINDS and len(ln.shape_m) >= 2)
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
                centerline=_points(ln.shape_m),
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
        if road and all(len(net.lanes[lid].shape_m) >= 2 for lid in road):
            lane_map.drivable_areas.append(_polygon(f"edge:{edge_id}", _edge_outline(net, road)))
    junction_lanes = {net.lanes[lid].edge_id[1:].rsplit("_", 1)[0] for lid in lane_ids if lid.startswith(":")}
    for jid in sorted(net.junctions):
        j = net.junctions[jid]
        if jid in junction_lanes and len(j.shape_m) >= 3:
            lane_map.drivable_areas.append(_polygon(f"junction:{jid}", j.shape_m))
    for edge_id in sorted(net.edges):
        edge = net.edges[edge_id]
        if edge.function != "crossing":
            continue
        junction = net.junctions.get(net.crossing_junction(edge_id))
        if junction is None or junction.junction_type != "traffic_light":
            continue
        for lid in edge.lane_ids:
            ln = net.lanes[lid]
            ring = np.concatenate(
                [offset_polyline(ln.shape_m, -ln.width_m / 2), offset_polyline(ln.shape_m, ln.width_m / 2)[::-1]]
            )
            lane_map.crosswalks.append(_polygon(f"crossing:{lid}", ring))
    return lane_map
