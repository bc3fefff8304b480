"""A parsed SUMO ``.net.xml``: lanes with their kind, edges, crossings, junctions, connections.

Parsed with ``xml.etree`` (no SUMO import needed), so the map export and the labels work from
the same facts SUMO simulates on.
"""

from __future__ import annotations

import enum
import functools
import gzip
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError

# vehicle classes whose lanes count as carriageway (road users the ego shares the road with)
CARRIAGEWAY_CLASSES = frozenset({"passenger", "bus", "truck", "delivery", "taxi", "private", "coach", "evehicle"})


class LaneKind(enum.Enum):
    """What a SUMO lane is, for the map export and the labels."""

    CARRIAGEWAY = "carriageway"
    SIDEWALK = "sidewalk"
    BIKE_LANE = "bike_lane"
    CROSSING = "crossing"
    WALKING_AREA = "walking_area"
    JUNCTION_CARRIAGEWAY = "junction_carriageway"  # internal lane of a vehicle connection
    OTHER = "other"


@dataclass(frozen=True)
class LaneInfo:
    """One lane.

    Attributes:
        lane_id: SUMO lane id.
        edge_id: Its edge.
        kind: Its :class:`LaneKind`.
        shape_m: (K, 2) float64 centreline in the direction of travel, m.
        width_m: Lane width, m.
        length_m: Lane length, m.
    """

    lane_id: str
    edge_id: str
    kind: LaneKind
    shape_m: np.ndarray
    width_m: float
    length_m: float


@dataclass(frozen=True)
class EdgeInfo:
    """One edge: ``function`` is SUMO's (``normal``, ``internal``, ``crossing``, ``walkingarea``)."""

    edge_id: str
    function: str
    from_node: str
    to_node: str
    lane_ids: tuple[str, ...]
    crossing_edges: tuple[str, ...]


@dataclass(frozen=True)
class JunctionInfo:
    """One junction: SUMO type (``traffic_light``, ``priority``, ...) and outline (K, 2), m."""

    junction_id: str
    junction_type: str
    shape_m: np.ndarray


@dataclass(frozen=True)
class Connection:
    """A lane-to-lane connection, through internal lane ``via`` ("" when none)."""

    from_lane: str
    to_lane: str
    via: str


@dataclass(frozen=True)
class SumoNet:
    """A parsed network."""

    lanes: dict[str, LaneInfo]
    edges: dict[str, EdgeInfo]
    junctions: dict[str, JunctionInfo]
    connections: tuple[Connection, ...]

    @functools.cached_property
    def pedestrian_road_edges(self) -> frozenset[str]:
        """Edges on which a pedestrian is on the carriageway: crossings, and vehicle edges without a sidewalk."""
        out = set()
        for eid, e in self.edges.items():
            kinds = {self.lanes[lid].kind for lid in e.lane_ids}
            if e.function == "crossing" or (
                e.function == "normal" and LaneKind.CARRIAGEWAY in kinds and LaneKind.SIDEWALK not in kinds
            ):
                out.add(eid)
        return frozenset(out)

    def crossing_junction(self, edge_id: str) -> str:
        """The junction a crossing edge lies in (SUMO names them ``:<junction>_c<k>``)."""
        return edge_id[1:].rsplit("_", 1)[0]


def parse_shape(text: str, where: str) -> np.ndarray:
    """``"x,y x,y ..."`` → (K, 2) float64."""
    try:
        pts = [tuple(float(v) for v in p.split(",")[:2]) for p in text.split()]
    except ValueError as exc:
        raise GraphsimInputError(f"{where}: bad shape '{text[:60]}'") from exc
    if not pts:
        raise GraphsimInputError(f"{where}: empty shape")
    return np.asarray(pts, dtype=np.float64).reshape(-1, 2)


def _allowed(lane: ET.Element, all_classes: frozenset[str]) -> frozenset[str]:
    if "allow" in lane.attrib:
        return frozenset(lane.attrib["allow"].split())
    if "disallow" in lane.attrib:
        return all_classes - frozenset(lane.attrib["disallow"].split())
    return all_classes


def _lane_kind(function: str, allowed: frozenset[str]) -> LaneKind:
    if function == "crossing":
        return LaneKind.CROSSING
    if function == "walkingarea":
        return LaneKind.WALKING_AREA
    road = bool(allowed & CARRIAGEWAY_CLASSES)
    if function == "internal":
        return LaneKind.JUNCTION_CARRIAGEWAY if road else LaneKind.OTHER
    if road:
        return LaneKind.CARRIAGEWAY
    if "pedestrian" in allowed:
        return LaneKind.SIDEWALK
    if "bicycle" in allowed:
        return LaneKind.BIKE_LANE
    return LaneKind.OTHER


_ALL_CLASSES = CARRIAGEWAY_CLASSES | {"pedestrian", "bicycle", "moped", "motorcycle", "emergency", "authority"}


def _attr(el: ET.Element, name: str, where: str) -> str:
    value = el.get(name)
    if value is None:
        raise GraphsimInputError(f"{where}: missing attribute '{name}'")
    return value


def _number(el: ET.Element, name: str, where: str, default: str | None = None) -> float:
    text = el.get(name, default) if default is not None else _attr(el, name, where)
    try:
        return float(text)
    except ValueError:
        raise GraphsimInputError(f"{where}: attribute '{name}' is not a number: {text!r}") from None


def _read_root(path: Path) -> ET.Element:
    """The root ``<net>`` element of a (possibly gzipped) network file."""
    try:
        if path.suffix == ".gz":  # SUMO reads gzipped networks too
            with gzip.open(path, "rb") as f:
                root = ET.parse(f).getroot()
        else:
            root = ET.parse(path).getroot()
    except (OSError, EOFError, ET.ParseError) as exc:
        raise GraphsimInputError(f"{path}: cannot read SUMO network: {exc}") from exc
    if root.tag != "net":
        raise GraphsimInputError(f"{path}: not a SUMO network (root element '{root.tag}')")
    return root


def _parse_edge(e: ET.Element, path: Path, lanes: dict[str, LaneInfo]) -> EdgeInfo:
    """One ``<edge>``; its lanes are added to ``lanes``."""
    function = e.get("function", "normal")
    edge_id = _attr(e, "id", f"{path}: an edge")
    where_edge = f"{path}: edge '{edge_id}'"
    if function == "normal":
        _attr(e, "from", where_edge)
        _attr(e, "to", where_edge)
    lane_ids = []
    for ln in e.iter("lane"):
        lane_id = _attr(ln, "id", f"{where_edge}: a lane")
        where = f"{path}: lane '{lane_id}'"
        lanes[lane_id] = LaneInfo(
            lane_id=lane_id,
            edge_id=edge_id,
            kind=_lane_kind(function, _allowed(ln, _ALL_CLASSES)),
            shape_m=parse_shape(_attr(ln, "shape", where), where),
            width_m=_number(ln, "width", where, default="3.2"),
            length_m=_number(ln, "length", where),
        )
        lane_ids.append(lane_id)
    if not lane_ids:
        raise GraphsimInputError(f"{where_edge}: has no lane")
    return EdgeInfo(
        edge_id=edge_id,
        function=function,
        from_node=e.get("from", ""),
        to_node=e.get("to", ""),
        lane_ids=tuple(lane_ids),
        crossing_edges=tuple(e.get("crossingEdges", "").split()),
    )


def _parse_junctions(root: ET.Element, path: Path) -> dict[str, JunctionInfo]:
    """The non-internal ``<junction>`` elements by id."""
    junctions = {}
    for j in root.iter("junction"):
        junction_id = _attr(j, "id", f"{path}: a junction")
        if j.get("type") == "internal":
            continue
        shape = j.get("shape")
        junctions[junction_id] = JunctionInfo(
            junction_id=junction_id,
            junction_type=j.get("type", ""),
            shape_m=parse_shape(shape, f"{path}: junction '{junction_id}'") if shape else np.zeros((0, 2)),
        )
    return junctions


def _check_edge_nodes(edges: dict[str, EdgeInfo], junctions: dict[str, JunctionInfo], path: Path) -> None:
    """Every normal edge's end nodes are junctions of the network."""
    for edge in edges.values():
        for node in (edge.from_node, edge.to_node) if edge.function == "normal" else ():
            if node not in junctions:
                raise GraphsimInputError(f"{path}: edge '{edge.edge_id}' names junction '{node}', which is not in it")


def _parse_connections(root: ET.Element, path: Path) -> tuple[Connection, ...]:
    """The ``<connection>`` elements, lane to lane, in file order."""
    connections = []
    for k, c in enumerate(root.iter("connection")):
        where = f"{path}: connection {k}"
        connections.append(
            Connection(
                from_lane=f"{_attr(c, 'from', where)}_{_attr(c, 'fromLane', where)}",
                to_lane=f"{_attr(c, 'to', where)}_{_attr(c, 'toLane', where)}",
                via=c.get("via", ""),
            )
        )
    return tuple(connections)


def read_net(path: str | Path) -> SumoNet:
    """Parse a ``.net.xml`` (or ``.net.xml.gz``).

    Checked before SUMO sees the file (SUMO 1.28 crashes on some malformed networks, e.g. an
    edge without ``from`` / ``to``).

    Raises:
        GraphsimInputError: The file is missing or not a SUMO network, or an element lacks an
            attribute it needs (the message names the file, element and attribute).
    """
    path = Path(path)
    root = _read_root(path)
    lanes: dict[str, LaneInfo] = {}
    edges: dict[str, EdgeInfo] = {}
    for e in root.iter("edge"):
        edge = _parse_edge(e, path, lanes)
        edges[edge.edge_id] = edge
    junctions = _parse_junctions(root, path)
    _check_edge_nodes(edges, junctions, path)
    connections = _parse_connections(root, path)
    if not edges:
        raise GraphsimInputError(f"{path}: a SUMO network without edges")
    return SumoNet(lanes=lanes, edges=edges, junctions=junctions, connections=connections)
