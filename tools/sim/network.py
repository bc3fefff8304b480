"""Varied urban grid networks, built with SUMO's ``netconvert`` from generated plain XML.

Each scene is a grid of junctions with per-gap block lengths; each street (a full row or
column) draws its lane count (2- or 4-lane roads), one-way-ness, bike lanes, sidewalk width and
speed limit. Inner junctions are signalised with some probability. Long blocks get an
unsignalised mid-block crossing by splitting the block's edges at a new node that carries a
pedestrian crossing; every junction carries crossings on all its arms, with walking areas.

Two networks are built from one spec: the *simulation* network (with the mid-block splits)
and the *map* network (the same streets unsplit). The exported lane map comes from the map
network, so neither the split points nor the hidden crossings leave a trace in it.
"""

from __future__ import annotations

import itertools
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError, require_extra
from graphsim.tools.sim.config import NetworkConfig


def sumo_binary(name: str) -> str:
    """Path of a SUMO executable from the ``eclipse-sumo`` wheel (extra ``sim``)."""
    require_extra("sumolib", "sim")
    import sumolib

    return str(sumolib.checkBinary(name))


def sumo_environment() -> dict[str, str]:
    """The environment for SUMO subprocesses: ``SUMO_HOME`` set so it finds its data files."""
    require_extra("sumo", "sim")
    import sumo

    env = dict(os.environ)
    env["SUMO_HOME"] = str(sumo.SUMO_HOME)
    return env


@dataclass(frozen=True)
class NodeSpec:
    """A network node: a grid junction or a mid-block crossing point."""

    node_id: str
    x_m: float
    y_m: float
    signalised: bool
    midblock: bool = False


@dataclass(frozen=True)
class StreetSpec:
    """Attributes shared by every block of one street."""

    lanes_per_direction: int
    one_way: bool
    bike_lanes: bool
    sidewalk_width_m: float
    speed_mps: float

    def __post_init__(self) -> None:
        if self.lanes_per_direction < 1 or self.sidewalk_width_m <= 0 or self.speed_mps <= 0:
            raise GraphsimInputError(f"invalid street spec: {self}")


@dataclass(frozen=True)
class BlockSpec:
    """One block between two adjacent grid junctions, in the street's forward direction.

    Attributes:
        from_node: Start junction (the one-way direction of a one-way street).
        to_node: End junction.
        street: The street's attributes.
        midblock_fraction: Where along the block the mid-block crossing lies, or ``None``.
        midblock_priority: Whether vehicles must yield at the mid-block crossing (a zebra).
        shape_m: Inner shape points of a curved block, from ``from_node`` to ``to_node``, m
            (empty: a straight block).
        junction_crossings: Whether the junctions at its ends carry a crossing over it (not over
            a roundabout's ring).
    """

    from_node: str
    to_node: str
    street: StreetSpec
    midblock_fraction: float | None
    midblock_priority: bool
    shape_m: tuple[tuple[float, float], ...] = ()
    junction_crossings: bool = True


@dataclass(frozen=True)
class NetworkSpec:
    """A whole scene's network before ``netconvert``."""

    nodes: tuple[NodeSpec, ...]
    blocks: tuple[BlockSpec, ...]


@dataclass(frozen=True)
class EdgeSpec:
    """One directed plain-XML edge."""

    edge_id: str
    from_node: str
    to_node: str
    street: StreetSpec


def _draw_street(rng: np.random.Generator, cfg: NetworkConfig) -> StreetSpec:
    return StreetSpec(
        lanes_per_direction=2 if rng.random() < cfg.four_lane_prob else 1,
        one_way=bool(rng.random() < cfg.one_way_prob),
        bike_lanes=bool(rng.random() < cfg.bike_lane_prob),
        sidewalk_width_m=round(float(rng.uniform(*cfg.sidewalk_width_m)), 2),
        speed_mps=float(cfg.speed_limits_mps[int(rng.integers(len(cfg.speed_limits_mps)))]),
    )


def draw_network(rng: np.random.Generator, cfg: NetworkConfig) -> NetworkSpec:
    """Draw one scene's grid network.

    One-way streets alternate direction (row/column parity) so the grid stays connected.
    """
    cols = int(rng.integers(cfg.grid_columns[0], cfg.grid_columns[1] + 1))
    rows = int(rng.integers(cfg.grid_rows[0], cfg.grid_rows[1] + 1))
    xs = np.concatenate([[0.0], np.cumsum(np.round(rng.uniform(*cfg.block_length_m, size=cols - 1), 1))])
    ys = np.concatenate([[0.0], np.cumsum(np.round(rng.uniform(*cfg.block_length_m, size=rows - 1), 1))])
    nodes = []
    for i in range(cols):
        for j in range(rows):
            inner = 0 < i < cols - 1 and 0 < j < rows - 1
            nodes.append(
                NodeSpec(f"n{i}_{j}", float(xs[i]), float(ys[j]), bool(inner and rng.random() < cfg.traffic_light_prob))
            )
    blocks = []
    # rows run along x, columns along y; parity flips the one-way direction street by street
    lines = [("row", j, [(i, j) for i in range(cols)]) for j in range(rows)]
    lines += [("col", i, [(i, j) for j in range(rows)]) for i in range(cols)]
    for _, index, cells in lines:
        street = _draw_street(rng, cfg)
        if street.one_way and index % 2 == 1:
            cells = cells[::-1]
        for (ia, ja), (ib, jb) in itertools.pairwise(cells):
            length = float(np.hypot(xs[ib] - xs[ia], ys[jb] - ys[ja]))
            mid = length >= cfg.midblock_min_block_m and rng.random() < cfg.midblock_prob
            blocks.append(
                BlockSpec(
                    from_node=f"n{ia}_{ja}",
                    to_node=f"n{ib}_{jb}",
                    street=street,
                    midblock_fraction=round(float(rng.uniform(0.35, 0.65)), 3) if mid else None,
                    midblock_priority=bool(rng.random() < 0.5),
                )
            )
    return NetworkSpec(nodes=tuple(nodes), blocks=tuple(blocks))


def _midblock_id(block: BlockSpec) -> str:
    return f"m_{block.from_node}_{block.to_node}"


def split_polyline(points_m: np.ndarray, fraction: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut a polyline at ``fraction`` of its length.

    Args:
        points_m: (K >= 2, 2) polyline, m.
        fraction: In (0, 1).

    Returns:
        ``(point, head, tail)``: the (2,) cut point, and the (K1, 2) / (K2, 2) pieces before and
        after it, each including the cut point.
    """
    seg = np.linalg.norm(np.diff(points_m, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    target = fraction * arc[-1]
    k = int(np.clip(np.searchsorted(arc, target, side="right") - 1, 0, len(seg) - 1))
    t = (target - arc[k]) / seg[k] if seg[k] > 0 else 0.0
    point = points_m[k] + t * (points_m[k + 1] - points_m[k])
    return point, np.vstack([points_m[: k + 1], point]), np.vstack([point, points_m[k + 1 :]])


def _shape_attr(points_m: np.ndarray) -> str:
    if len(points_m) <= 2:
        return ""
    return ' shape="' + " ".join(f"{x:.2f},{y:.2f}" for x, y in points_m) + '"'


def plain_xml(spec: NetworkSpec, with_midblock: bool) -> tuple[str, str, str]:
    """Plain-XML node, edge and connection files of a network.

    Args:
        spec: The network.
        with_midblock: Split blocks at their mid-block crossings (the simulation network)
            or not (the map network).

    Returns:
        ``(nodes_xml, edges_xml, connections_xml)``.
    """
    coords = {n.node_id: (n.x_m, n.y_m) for n in spec.nodes}
    node_lines = [
        f'  <node id="{n.node_id}" x="{n.x_m:.2f}" y="{n.y_m:.2f}" '
        f'type="{"traffic_light" if n.signalised else "priority"}"/>'
        for n in spec.nodes
    ]
    edges: list[EdgeSpec] = []
    crossings: list[tuple[str, list[str], bool]] = []
    # arms[node] = edges of each incident block touching that node, for its junction crossings
    arms: dict[str, list[list[str]]] = {n.node_id: [] for n in spec.nodes}
    shapes: dict[str, np.ndarray] = {}
    for b in spec.blocks:
        chain = [b.from_node, b.to_node]
        line = np.array([coords[b.from_node], *b.shape_m, coords[b.to_node]], dtype=np.float64)
        pieces = [line]
        if with_midblock and b.midblock_fraction is not None:
            m = _midblock_id(b)
            point, head, tail = split_polyline(line, b.midblock_fraction)
            node_lines.append(f'  <node id="{m}" x="{point[0]:.2f}" y="{point[1]:.2f}" type="priority"/>')
            chain = [b.from_node, m, b.to_node]
            pieces = [head, tail]
        forward = [EdgeSpec(f"{u}__{v}", u, v, b.street) for u, v in itertools.pairwise(chain)]
        backward = (
            [] if b.street.one_way else [EdgeSpec(f"{v}__{u}", v, u, b.street) for u, v in itertools.pairwise(chain)]
        )
        for k, piece in enumerate(pieces):
            shapes[forward[k].edge_id] = piece
            if backward:
                shapes[backward[k].edge_id] = piece[::-1]
        edges += forward + backward
        if b.junction_crossings:
            arms[b.from_node].append([forward[0].edge_id] + ([backward[0].edge_id] if backward else []))
            arms[b.to_node].append([forward[-1].edge_id] + ([backward[-1].edge_id] if backward else []))
        if len(chain) == 3:
            crossings.append(
                (chain[1], [forward[0].edge_id] + ([backward[0].edge_id] if backward else []), b.midblock_priority)
            )
    for node_id, node_arms in arms.items():
        crossings += [(node_id, arm, False) for arm in node_arms]
    edge_lines = []
    for e in edges:
        s = e.street
        bike = f' bikeLaneWidth="{1.5:.2f}"' if s.bike_lanes else ""
        shape = _shape_attr(shapes[e.edge_id])
        edge_lines.append(
            f'  <edge id="{e.edge_id}" from="{e.from_node}" to="{e.to_node}" numLanes="{s.lanes_per_direction}" '
            f'speed="{s.speed_mps:.2f}" sidewalkWidth="{s.sidewalk_width_m:.2f}"{bike}{shape}/>'
        )
    crossing_lines = [
        f"  <crossing node={quoteattr(node)} edges={quoteattr(' '.join(sorted(arm)))}"
        f' priority="{"true" if prio else "false"}"/>'
        for node, arm, prio in crossings
    ]
    return (
        "<nodes>\n" + "\n".join(node_lines) + "\n</nodes>\n",
        "<edges>\n" + "\n".join(edge_lines) + "\n</edges>\n",
        "<connections>\n" + "\n".join(crossing_lines) + "\n</connections>\n",
    )


def netconvert(nodes_xml: str, edges_xml: str, connections_xml: str, out_dir: Path, name: str, seed: int) -> Path:
    """Run ``netconvert`` on plain XML and return the ``.net.xml`` path.

    Raises:
        GraphsimInputError: ``netconvert`` failed; the message carries its error output.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {ext: out_dir / f"{name}.{ext}.xml" for ext in ("nod", "edg", "con")}
    for ext, text in zip(("nod", "edg", "con"), (nodes_xml, edges_xml, connections_xml), strict=True):
        paths[ext].write_text(text)
    net = out_dir / f"{name}.net.xml"
    cmd = [
        sumo_binary("netconvert"),
        "--node-files", str(paths["nod"]),
        "--edge-files", str(paths["edg"]),
        "--connection-files", str(paths["con"]),
        "--walkingareas", "true",
        "--no-turnarounds", "true",
        "--offset.disable-normalization", "true",
        "--junctions.corner-detail", "5",
        "--tls.default-type", "static",
        "--seed", str(seed),
        "--no-warnings", "true",
        "--output-file", str(net),
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, env=sumo_environment(), check=False)
    if proc.returncode != 0 or not net.exists():
        raise GraphsimInputError(f"netconvert failed for {paths['edg']}: {proc.stderr.strip()[-2000:]}")
    return net


@dataclass(frozen=True)
class SceneNetworks:
    """The two networks of a scene (see module docstring)."""

    sim_net: Path
    map_net: Path
    spec: NetworkSpec


def build_networks(spec: NetworkSpec, out_dir: Path, seed: int) -> SceneNetworks:
    """Build the simulation and the map network of a spec into ``out_dir``."""
    sim = netconvert(*plain_xml(spec, with_midblock=True), out_dir, "sim", seed)
    plain = netconvert(*plain_xml(spec, with_midblock=False), out_dir, "map", seed)
    return SceneNetworks(sim_net=sim, map_net=plain, spec=spec)
