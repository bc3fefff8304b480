"""A SUMO scenario for a network that comes without demand: graphsim's generated demand on it.

``graphsim sim --net NET.net.xml`` writes ``DIR/scenario/`` (routes, parking areas and a
``.sumocfg`` naming them and the network), then records that configuration exactly as
``--sumocfg`` records any scenario. The demand is :func:`graphsim.tools.sim.demand.write_demand`'s
(cars, buses, deliveries, parked cars, bicycles, law-abiding / risky walkers, curb-standers,
groups), its rates scaled by the network's carriageway length over :data:`REFERENCE_ROAD_M` (a
generated scene's), so a city network is as busy per street as a generated scene. Origins and
destinations are drawn blindly, so SUMO is told to skip unroutable trips (``ignore-route-errors``)
and to teleport vehicles stuck for two minutes, as in generated scenes.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.tools.sim.config import SimConfig
from graphsim.tools.sim.demand import write_demand
from graphsim.tools.sim.sumonet import LaneKind, SumoNet, read_net

# carriageway length of a typical generated scene (a 3-4 x 3-4 grid of 70-140 m blocks, both directions), m
REFERENCE_ROAD_M = 5000.0
SCENARIO_SUBDIR = "scenario"
SUMOCFG_NAME = "generated.sumocfg"


def road_length_m(net: SumoNet) -> float:
    """Summed length of the network's carriageway lanes' edges (one lane per edge), m."""
    total = 0.0
    for e in net.edges.values():
        if e.function == "normal":
            lanes = [net.lanes[lid] for lid in e.lane_ids if net.lanes[lid].kind is LaneKind.CARRIAGEWAY]
            total += lanes[0].length_m if lanes else 0.0
    return total


def demand_scale(net: SumoNet) -> float:
    """Factor on the demand's rates and counts: road length over a generated scene's, at least 1."""
    return max(1.0, round(road_length_m(net) / REFERENCE_ROAD_M, 3))


def write_net_scenario(net_path: str | Path, config: SimConfig, out_dir: Path) -> Path:
    """Write generated demand for ``net_path`` and a ``.sumocfg`` running it into ``out_dir``.

    Raises:
        GraphsimInputError: The network is unreadable, or has no sidewalks (pedestrians need them;
            the message says how to add them with ``netconvert``).
    """
    net_path = Path(net_path).resolve()
    net = read_net(net_path)
    if not any(ln.kind is LaneKind.SIDEWALK for ln in net.lanes.values()):
        raise GraphsimInputError(
            f"{net_path}: the network has no sidewalks, so pedestrians cannot walk on it; rebuild it with "
            "netconvert --sidewalks.guess true --crossings.guess true --walkingareas true"
        )
    if not any(ln.kind is LaneKind.CARRIAGEWAY for ln in net.lanes.values()):
        raise GraphsimInputError(f"{net_path}: the network has no carriageway lanes for cars")
    scale = demand_scale(net)
    d = config.demand
    demand = dataclasses.replace(
        d,
        car_rate_per_s=d.car_rate_per_s * scale,
        bicycle_rate_per_s=d.bicycle_rate_per_s * scale,
        pedestrian_rate_per_s=d.pedestrian_rate_per_s * scale,
        bus_count=round(d.bus_count * scale),
        stopped_vehicle_count=round(d.stopped_vehicle_count * scale),
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    end_s = config.warmup_s + config.duration_s
    routes, additional = write_demand(np.random.default_rng([config.seed, 0, 2]), net, demand, end_s, out_dir)
    cfg = out_dir / SUMOCFG_NAME
    cfg.write_text(
        "<configuration>\n"
        "  <input>\n"
        f"    <net-file value={quoteattr(str(net_path))}/>\n"
        f"    <route-files value={quoteattr(routes.name)}/>\n"
        f"    <additional-files value={quoteattr(additional.name)}/>\n"
        "  </input>\n"
        f'  <time><begin value="0"/><end value="{end_s}"/></time>\n'
        '  <processing><ignore-route-errors value="true"/><time-to-teleport value="120"/></processing>\n'
        f"  <!-- graphsim generated demand, rates x {scale} (road length / {REFERENCE_ROAD_M:.0f} m) -->\n"
        "</configuration>\n"
    )
    return cfg
