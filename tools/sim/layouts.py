"""Road-layout families: one scene's network spec, drawn for its family (see ``families``).

Every family ends as a :class:`~graphsim.tools.sim.network.NetworkSpec` (junctions plus blocks
with their streets, shape points and mid-block crossings), which ``network`` turns into the
simulation and the map network, so every family has the same streets (lane counts, sidewalks,
bike lanes, speed limits), signalised junctions, crossings on every junction arm and
unsignalised mid-block crossings on long blocks, and the same demand runs on all of them:

- ``grid``: the original axis-aligned grid (:func:`~graphsim.tools.sim.network.draw_network`);
- ``rotated_grid``: that grid rotated to a heading;
- ``irregular_grid``: that grid sheared (non-right angles), its junctions jittered and some of
  its blocks curved (shape points on a circular arc), at a heading;
- ``spider`` / ``random``: the topology of ``netgenerate --spider`` / ``--rand`` (read back
  from its plain XML), at a heading;
- ``arterial``: a multi-lane, mostly signalised arterial with side streets of 0–2 blocks on each
  side (T-junctions where there are none, dead ends at their outer ends) and back streets
  linking neighbouring side streets, at a heading;
- ``roundabout``: a one-way ring (``netconvert`` makes it a roundabout) whose radial arms end on
  a ring of local streets, at a heading.

Only grids have one-way streets (alternating by street, so every junction stays reachable).
"""

from __future__ import annotations

import math
import subprocess
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.tools.sim.config import NetworkConfig
from graphsim.tools.sim.families import LayoutFamily
from graphsim.tools.sim.network import (
    BlockSpec,
    NetworkSpec,
    NodeSpec,
    StreetSpec,
    _draw_street,
    draw_network,
    sumo_binary,
    sumo_environment,
)


@dataclass(frozen=True)
class Layout:
    """One scene's drawn layout.

    Attributes:
        family: Its family.
        params: What was drawn for it (the manifest's ``layout``), plain JSON values.
        spec: The network spec.
    """

    family: LayoutFamily
    params: dict[str, Any]
    spec: NetworkSpec


def family_of_scene(families: tuple[str, ...], scene: int) -> LayoutFamily:
    """The family of scene ``scene``: round-robin over ``families``, so each gets an equal share."""
    return LayoutFamily(families[scene % len(families)])


def _uniform(rng: np.random.Generator, lo_hi: tuple[float, float], digits: int = 2) -> float:
    return round(float(rng.uniform(*lo_hi)), digits)


def _integer(rng: np.random.Generator, lo_hi: tuple[int, int]) -> int:
    return int(rng.integers(lo_hi[0], lo_hi[1] + 1))


def _two_way(street: StreetSpec) -> StreetSpec:
    return replace(street, one_way=False)


def _polyline_length_m(points_m: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points_m, axis=0), axis=1).sum())


def _block(
    rng: np.random.Generator,
    cfg: NetworkConfig,
    from_node: str,
    to_node: str,
    street: StreetSpec,
    line_m: np.ndarray,
    junction_crossings: bool = True,
    midblock: bool = True,
) -> BlockSpec:
    """A block along ``line_m`` ((K, 2), from ``from_node`` to ``to_node``) with a mid-block crossing
    drawn as in grids."""
    mid = midblock and _polyline_length_m(line_m) >= cfg.midblock_min_block_m and rng.random() < cfg.midblock_prob
    return BlockSpec(
        from_node=from_node,
        to_node=to_node,
        street=street,
        midblock_fraction=round(float(rng.uniform(0.35, 0.65)), 3) if mid else None,
        midblock_priority=bool(rng.random() < 0.5),
        shape_m=tuple((round(float(x), 2), round(float(y), 2)) for x, y in line_m[1:-1]),
        junction_crossings=junction_crossings,
    )


def _transformed(spec: NetworkSpec, matrix: np.ndarray, jitter_m: dict[str, np.ndarray] | None = None) -> NetworkSpec:
    """Apply a 2x2 linear map about the nodes' centroid (then per-node jitter) to nodes and shape points.

    A shape point moves with the linear map plus the blend of its block's end jitters by arc position.
    """
    xy = np.array([(n.x_m, n.y_m) for n in spec.nodes])
    centre = xy.mean(axis=0)
    moved = {n.node_id: (np.array([n.x_m, n.y_m]) - centre) @ matrix.T for n in spec.nodes}
    shift = jitter_m or {}
    zero = np.zeros(2)
    nodes = tuple(
        replace(n, x_m=round(float(p[0] + shift.get(n.node_id, zero)[0]), 2),
                y_m=round(float(p[1] + shift.get(n.node_id, zero)[1]), 2))
        for n, p in ((n, moved[n.node_id]) for n in spec.nodes)
    )  # fmt: skip
    blocks = []
    for b in spec.blocks:
        if not b.shape_m:
            blocks.append(b)
            continue
        pts = (np.array(b.shape_m) - centre) @ matrix.T
        a0, a1 = shift.get(b.from_node, zero), shift.get(b.to_node, zero)
        t = np.linspace(0.0, 1.0, len(pts) + 2)[1:-1, None]
        pts = pts + (1 - t) * a0 + t * a1
        blocks.append(replace(b, shape_m=tuple((round(float(x), 2), round(float(y), 2)) for x, y in pts)))
    return NetworkSpec(nodes=nodes, blocks=tuple(blocks))


def _rotation(heading_deg: float) -> np.ndarray:
    a = math.radians(heading_deg)
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def _arc_points(a: np.ndarray, b: np.ndarray, bulge_m: float, count: int = 5) -> np.ndarray:
    """(count, 2) inner points of a circular arc from ``a`` to ``b`` bulging ``bulge_m`` to its left."""
    chord = b - a
    length = float(np.linalg.norm(chord))
    normal = np.array([-chord[1], chord[0]]) / length
    s = np.linspace(0.0, 1.0, count + 2)[1:-1]
    # a parabola through the ends with the given sagitta: within millimetres of the arc for small bulges
    return a + s[:, None] * chord + (4.0 * bulge_m * s * (1.0 - s))[:, None] * normal


def _grid(rng: np.random.Generator, cfg: NetworkConfig) -> tuple[NetworkSpec, dict[str, Any]]:
    spec = draw_network(rng, cfg)
    xs = sorted({n.x_m for n in spec.nodes})
    ys = sorted({n.y_m for n in spec.nodes})
    return spec, {"columns": len(xs), "rows": len(ys)}


def _rotated_grid(rng: np.random.Generator, cfg: NetworkConfig) -> tuple[NetworkSpec, dict[str, Any]]:
    spec, params = _grid(rng, cfg)
    heading = _uniform(rng, cfg.heading_deg)
    return _transformed(spec, _rotation(heading)), {**params, "heading_deg": heading}


def _irregular_grid(rng: np.random.Generator, cfg: NetworkConfig) -> tuple[NetworkSpec, dict[str, Any]]:
    spec, params = _grid(rng, cfg)
    shear = _uniform(rng, cfg.shear_deg) * (1 if rng.random() < 0.5 else -1)
    jitter = _uniform(rng, cfg.jitter_m)
    heading = _uniform(rng, cfg.heading_deg)
    coords = {n.node_id: np.array([n.x_m, n.y_m]) for n in spec.nodes}
    curved = 0
    blocks = []
    for b in spec.blocks:
        if rng.random() < cfg.curve_prob:
            bulge = _uniform(rng, cfg.curve_bulge_m) * (1 if rng.random() < 0.5 else -1)
            line = np.vstack([coords[b.from_node], _arc_points(coords[b.from_node], coords[b.to_node], bulge),
                              coords[b.to_node]])  # fmt: skip
            blocks.append(replace(b, shape_m=tuple(map(tuple, np.round(line[1:-1], 2).tolist()))))
            curved += 1
        else:
            blocks.append(b)
    shifts = {n.node_id: rng.uniform(-jitter, jitter, size=2) for n in spec.nodes}
    matrix = _rotation(heading) @ np.array([[1.0, math.tan(math.radians(shear))], [0.0, 1.0]])
    spec = _transformed(NetworkSpec(spec.nodes, tuple(blocks)), matrix, shifts)
    return spec, {**params, "shear_deg": shear, "jitter_m": jitter, "heading_deg": heading, "curved_blocks": curved}


def _signalised(rng: np.random.Generator, cfg: NetworkConfig, degree: int) -> bool:
    return degree >= 3 and bool(rng.random() < cfg.traffic_light_prob)


def _from_graph(
    rng: np.random.Generator,
    cfg: NetworkConfig,
    coords: dict[str, np.ndarray],
    pairs: list[tuple[str, str, np.ndarray]],
    heading_deg: float,
) -> NetworkSpec:
    """A spec from an undirected graph: node positions and ``(a, b, (K, 2) line)`` blocks, two-way streets."""
    degree = dict.fromkeys(coords, 0)
    for a, b, _ in pairs:
        degree[a] += 1
        degree[b] += 1
    nodes = tuple(
        NodeSpec(
            nid, round(float(coords[nid][0]), 2), round(float(coords[nid][1]), 2), _signalised(rng, cfg, degree[nid])
        )
        for nid in sorted(coords)
        if degree[nid]
    )
    blocks = tuple(_block(rng, cfg, a, b, _two_way(_draw_street(rng, cfg)), line) for a, b, line in pairs)
    return _transformed(NetworkSpec(nodes, blocks), _rotation(heading_deg))


def _netgenerate_graph(
    args: list[str], work_dir: Path, seed: int
) -> tuple[dict[str, np.ndarray], list[tuple[str, str, np.ndarray]]]:
    """Run ``netgenerate`` and read its topology back from plain XML: node positions and undirected
    blocks ``(a, b, line)`` with ``a < b``, sorted."""
    work_dir.mkdir(parents=True, exist_ok=True)
    prefix = work_dir / "netgenerate"
    cmd = [
        sumo_binary("netgenerate"), *args,
        "--seed", str(seed),
        "--no-turnarounds", "true",
        "--offset.disable-normalization", "true",
        "--no-warnings", "true",
        "--output-file", str(prefix) + ".net.xml",
        "--plain-output-prefix", str(prefix),
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, env=sumo_environment(), check=False)
    nod, edg = Path(f"{prefix}.nod.xml"), Path(f"{prefix}.edg.xml")
    if proc.returncode != 0 or not nod.exists() or not edg.exists():
        raise GraphsimInputError(f"netgenerate {' '.join(args)} failed: {proc.stderr.strip()[-2000:]}")
    coords = {
        n.get("id", ""): np.array([float(n.get("x", "nan")), float(n.get("y", "nan"))])
        for n in ET.parse(nod).getroot().iter("node")
    }
    lines: dict[tuple[str, str], np.ndarray] = {}
    for e in ET.parse(edg).getroot().iter("edge"):
        a, b = e.get("from", ""), e.get("to", "")
        if a == b or a not in coords or b not in coords:
            continue
        key = (a, b) if a < b else (b, a)
        if key in lines:
            continue
        shape = e.get("shape")
        inner = np.array([[float(v) for v in p.split(",")[:2]] for p in shape.split()]) if shape else np.zeros((0, 2))
        line = np.vstack([coords[a], inner, coords[b]]) if a < b else np.vstack([coords[a], inner, coords[b]])[::-1]
        lines[key] = line
    pairs = [(a, b, lines[(a, b)]) for a, b in sorted(lines) if _polyline_length_m(lines[(a, b)]) >= 20.0]
    return coords, pairs


def _spider(
    rng: np.random.Generator, cfg: NetworkConfig, work_dir: Path, seed: int
) -> tuple[NetworkSpec, dict[str, Any]]:
    arms, circles = _integer(rng, cfg.spider_arms), _integer(rng, cfg.spider_circles)
    radius = _uniform(rng, cfg.spider_radius_m, 1)
    heading = _uniform(rng, cfg.heading_deg)
    args = ["--spider", "true", "--spider.arm-number", str(arms), "--spider.circle-number", str(circles),
            "--spider.space-radius", f"{radius:.1f}"]  # fmt: skip
    coords, pairs = _netgenerate_graph(args, work_dir, seed)
    spec = _from_graph(rng, cfg, coords, pairs, heading)
    return spec, {"arms": arms, "circles": circles, "ring_spacing_m": radius, "heading_deg": heading}


def _random(
    rng: np.random.Generator, cfg: NetworkConfig, work_dir: Path, seed: int
) -> tuple[NetworkSpec, dict[str, Any]]:
    iterations = _integer(rng, cfg.random_iterations)
    heading = _uniform(rng, cfg.heading_deg)
    lo, hi = cfg.block_length_m
    args = ["--rand", "true", "--rand.iterations", str(iterations), "--rand.min-distance", f"{lo:.1f}",
            "--rand.max-distance", f"{hi:.1f}", "--rand.min-angle", "40", "--rand.connectivity", "0.9",
            "--rand.neighbor-dist1", "0", "--rand.neighbor-dist2", "0", "--rand.grid", "false"]  # fmt: skip
    coords, pairs = _netgenerate_graph(args, work_dir, seed)
    spec = _from_graph(rng, cfg, coords, pairs, heading)
    return spec, {"iterations": iterations, "junctions": len(spec.nodes), "heading_deg": heading}


def _arterial(rng: np.random.Generator, cfg: NetworkConfig) -> tuple[NetworkSpec, dict[str, Any]]:
    n_blocks = _integer(rng, cfg.arterial_blocks)
    lanes = _integer(rng, cfg.arterial_lanes)
    heading = _uniform(rng, cfg.heading_deg)
    xs = np.concatenate([[0.0], np.cumsum(np.round(rng.uniform(*cfg.block_length_m, size=n_blocks), 1))])
    coords: dict[str, np.ndarray] = {f"a{i}": np.array([x, 0.0]) for i, x in enumerate(xs)}
    arterial = StreetSpec(lanes, False, bool(rng.random() < cfg.bike_lane_prob),
                          _uniform(rng, cfg.sidewalk_width_m), float(max(cfg.speed_limits_mps)))  # fmt: skip
    blocks: list[tuple[str, str, StreetSpec]] = [(f"a{i}", f"a{i + 1}", arterial) for i in range(n_blocks)]
    inner = range(1, n_blocks)
    tee = {i: bool(rng.random() < cfg.t_junction_prob) for i in inner}
    # at least one T-junction, and a crossroads too when there are two inner junctions
    if not any(tee.values()):
        tee[1] = True
    if all(tee.values()) and n_blocks > 2:
        tee[n_blocks - 1] = False
    tee_side = {i: 1 if rng.random() < 0.5 else -1 for i in inner}
    depth = {
        (i, side): 0 if tee[i] and side != tee_side[i] else _integer(rng, cfg.side_street_depth)
        for i in inner
        for side in (1, -1)
    }
    t_junctions, dead_ends = sum(tee.values()), 0
    for (i, side), d in depth.items():
        if d == 0:
            continue
        street = _two_way(replace(_draw_street(rng, cfg), lanes_per_direction=1))
        prev, y = f"a{i}", 0.0
        for k in range(1, d + 1):
            y += side * _uniform(rng, (0.7 * cfg.block_length_m[0], cfg.block_length_m[1]), 1)
            node = f"s{i}_{'p' if side > 0 else 'm'}{k}"
            coords[node] = np.array([xs[i], y])
            blocks.append((prev, node, street))
            prev = node
        dead_ends += 1
    back = 0
    for i in range(1, n_blocks - 1):
        for side in (1, -1):
            if depth[(i, side)] >= 1 and depth[(i + 1, side)] >= 1 and rng.random() < cfg.back_street_prob:
                tag = "p" if side > 0 else "m"
                blocks.append((f"s{i}_{tag}1", f"s{i + 1}_{tag}1", _two_way(_draw_street(rng, cfg))))
                back += 1
    degree = dict.fromkeys(coords, 0)
    for a, b, _ in blocks:
        degree[a] += 1
        degree[b] += 1
    # where local streets cross the arterial it is signalised; T-junctions and local ones as in grids
    nodes = tuple(
        NodeSpec(nid, float(coords[nid][0]), float(coords[nid][1]),
                 (degree[nid] >= 4 and nid.startswith("a")) or _signalised(rng, cfg, degree[nid]))
        for nid in sorted(coords)
    )  # fmt: skip
    specs = tuple(_block(rng, cfg, a, b, st, np.vstack([coords[a], coords[b]])) for a, b, st in blocks)
    spec = _transformed(NetworkSpec(nodes, specs), _rotation(heading))
    params = {"arterial_blocks": n_blocks, "lanes_per_direction": lanes, "t_junctions": t_junctions,
              "dead_ends": dead_ends, "back_streets": back, "heading_deg": heading}  # fmt: skip
    return spec, params


def _roundabout(rng: np.random.Generator, cfg: NetworkConfig) -> tuple[NetworkSpec, dict[str, Any]]:
    arms = _integer(rng, cfg.roundabout_arms)
    radius = _uniform(rng, cfg.roundabout_radius_m, 1)
    heading = _uniform(rng, cfg.heading_deg)
    angles = 2 * math.pi * (np.arange(arms) + rng.uniform(-0.12, 0.12, size=arms)) / arms
    coords: dict[str, np.ndarray] = {}
    for k, a in enumerate(angles):
        coords[f"r{k}"] = radius * np.array([math.cos(a), math.sin(a)])
        coords[f"o{k}"] = (radius + _uniform(rng, cfg.arm_length_m, 1)) * np.array([math.cos(a), math.sin(a)])
    ring = StreetSpec(1, True, False, _uniform(rng, cfg.sidewalk_width_m), float(min(cfg.speed_limits_mps)))
    blocks = []
    for k in range(arms):
        # the ring runs counter-clockwise (right-hand traffic) on an arc through the ring nodes
        a0, a1 = angles[k], angles[(k + 1) % arms] + (2 * math.pi if k == arms - 1 else 0.0)
        t = np.linspace(a0, a1, 8)
        line = radius * np.stack([np.cos(t), np.sin(t)], axis=1)
        blocks.append(_block(rng, cfg, f"r{k}", f"r{(k + 1) % arms}", ring, line, junction_crossings=False,
                             midblock=False))  # fmt: skip
    for k in range(arms):
        street = _two_way(_draw_street(rng, cfg))
        blocks.append(_block(rng, cfg, f"r{k}", f"o{k}", street, np.vstack([coords[f"r{k}"], coords[f"o{k}"]])))
    for k in range(arms):
        a, b = f"o{k}", f"o{(k + 1) % arms}"
        street = _two_way(_draw_street(rng, cfg))
        blocks.append(_block(rng, cfg, a, b, street, np.vstack([coords[a], coords[b]])))
    nodes = tuple(
        NodeSpec(nid, float(coords[nid][0]), float(coords[nid][1]),
                 nid.startswith("o") and bool(rng.random() < cfg.traffic_light_prob))
        for nid in sorted(coords)
    )  # fmt: skip
    spec = _transformed(NetworkSpec(nodes, tuple(blocks)), _rotation(heading))
    return spec, {"arms": arms, "radius_m": radius, "heading_deg": heading}


def draw_layout(
    rng: np.random.Generator, cfg: NetworkConfig, family: LayoutFamily, work_dir: Path, seed: int
) -> Layout:
    """Draw one scene's layout of ``family``.

    Args:
        rng: The scene's network generator.
        cfg: Network parameters.
        family: The layout family.
        work_dir: Scratch folder (``netgenerate``'s files).
        seed: Seeds ``netgenerate``.

    Raises:
        GraphsimInputError: ``netgenerate`` failed.
    """
    if family is LayoutFamily.GRID:
        spec, params = _grid(rng, cfg)
    elif family is LayoutFamily.ROTATED_GRID:
        spec, params = _rotated_grid(rng, cfg)
    elif family is LayoutFamily.IRREGULAR_GRID:
        spec, params = _irregular_grid(rng, cfg)
    elif family is LayoutFamily.SPIDER:
        spec, params = _spider(rng, cfg, work_dir, seed)
    elif family is LayoutFamily.RANDOM:
        spec, params = _random(rng, cfg, work_dir, seed)
    elif family is LayoutFamily.ARTERIAL:
        spec, params = _arterial(rng, cfg)
    else:
        spec, params = _roundabout(rng, cfg)
    midblocks = sum(b.midblock_fraction is not None for b in spec.blocks)
    signals = sum(n.signalised for n in spec.nodes)
    return Layout(
        family=family,
        params={**params, "junctions": len(spec.nodes), "blocks": len(spec.blocks), "midblock_crossings": midblocks,
                "signalised_junctions": signals},
        spec=spec,
    )  # fmt: skip
