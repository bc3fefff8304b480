"""Traffic demand of a generated scene as SUMO route and additional XML.

Road users: passenger cars and delivery vans on trips (routed by SUMO at insertion), buses that
stop at the roadside twice, vans that stop on their lane (deliveries), cars parked in on-street
parking areas, bicycles (which take bike lanes where a street has them) and pedestrians of four
behaviour types:

- law-abiding walkers (SUMO defaults: wait for green and for gaps);
- risky walkers: cross on red after a short wait (``jmDriveAfterRedTime``), ignore approaching
  vehicles with some probability and speed (``jmIgnoreFoeProb`` / ``jmIgnoreFoeSpeed``) and
  accept short gaps (``jmCrossingGap``);
- curb-standers: walk to the kerb at a block's end, stop on the sidewalk for 10–40 s, then walk
  back along the same sidewalk without crossing;
- groups of 2–4 walkers sharing one plan, departing together.

Law-abiding and risky walkers run errands of 2–4 stages, each either to the opposite sidewalk
of the street they are on (a street crossing) or to a sidewalk some distance away.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphsim.tools.sim.config import DemandConfig
from graphsim.tools.sim.sumonet import LaneKind, SumoNet

# vType id -> (SUMO attributes); sizes are what the logs report (FCD carries none)
VEHICLE_TYPES: dict[str, str] = {
    "car": 'vClass="passenger" length="4.50" width="1.80" height="1.50" sigma="0.5" speedDev="0.1"',
    "van": 'vClass="delivery" length="6.00" width="2.10" height="2.50" sigma="0.5" speedDev="0.1"',
    "bus": 'vClass="bus" length="12.00" width="2.55" height="3.20" sigma="0.3"',
    "bike": 'vClass="bicycle" length="1.70" width="0.65" height="1.70" speedDev="0.15"',
    "ped_law": 'vClass="pedestrian" length="0.25" width="0.50" height="1.75" speedDev="0.12"',
    "ped_risky": (
        'vClass="pedestrian" length="0.25" width="0.50" height="1.75" speedDev="0.15" speedFactor="1.15" '
        'jmDriveAfterRedTime="4" jmIgnoreFoeProb="0.5" jmIgnoreFoeSpeed="6" jmCrossingGap="3" impatience="1"'
    ),
}


_ID = "@ID@"


@dataclass(frozen=True)
class Departure:
    """One route-file element, kept with its depart time so the file can be sorted."""

    depart_s: float
    key: str
    xml: str  # with the placeholder ``_ID`` where the element's id goes


def _road_edges(net: SumoNet) -> list[str]:
    return sorted(
        eid
        for eid, e in net.edges.items()
        if e.function == "normal" and any(net.lanes[lid].kind == LaneKind.CARRIAGEWAY for lid in e.lane_ids)
    )


def _first_road_lane(net: SumoNet, edge_id: str) -> str:
    """The rightmost carriageway lane of an edge (SUMO's lowest-index vehicle lane)."""
    return next(lid for lid in net.edges[edge_id].lane_ids if net.lanes[lid].kind == LaneKind.CARRIAGEWAY)


def _sidewalk_lane(net: SumoNet, edge_id: str) -> str | None:
    return next((lid for lid in net.edges[edge_id].lane_ids if net.lanes[lid].kind == LaneKind.SIDEWALK), None)


def _midpoint(net: SumoNet, edge_id: str) -> np.ndarray:
    shape = net.lanes[net.edges[edge_id].lane_ids[0]].shape_m
    return shape[len(shape) // 2]


def _pick_far(rng: np.random.Generator, net: SumoNet, edges: list[str], origin: str, min_m: float) -> str:
    """A destination edge at least ``min_m`` (straight line) from the origin, or the farthest of a few draws."""
    best, best_d = edges[0], -1.0
    o = _midpoint(net, origin)
    for _ in range(8):
        e = edges[int(rng.integers(len(edges)))]
        d = float(np.linalg.norm(_midpoint(net, e) - o))
        if d >= min_m and e != origin:
            return e
        if d > best_d and e != origin:
            best, best_d = e, d
    return best


def _trip_ends(rng: np.random.Generator, net: SumoNet, edges: list[str], min_m: float) -> tuple[str, str]:
    """A random origin edge and a destination at least ``min_m`` from it (see :func:`_pick_far`)."""
    origin = edges[int(rng.integers(len(edges)))]
    return origin, _pick_far(rng, net, edges, origin, min_m)


def _first_half_time_s(rng: np.random.Generator, end_s: float) -> float:
    """A departure time in the first half of the run, s, to 0.1 s."""
    return round(float(rng.uniform(0.0, end_s / 2)), 1)


def _times(rng: np.random.Generator, rate_per_s: float, end_s: float) -> np.ndarray:
    n = int(rng.poisson(rate_per_s * end_s))
    return np.sort(np.round(rng.uniform(0.0, end_s, size=n), 1))


def _trip(depart_s: float, key: str, vtype: str, origin: str, dest: str, attrs: str, stops: str = "") -> Departure:
    """A vehicle's trip from edge ``origin`` to ``dest`` with further trip attributes ``attrs`` and
    its ``<stop>`` elements ``stops`` (none: an empty element)."""
    head = f'  <trip id="{_ID}" type="{vtype}" depart="{depart_s:.1f}" from="{origin}" to="{dest}" {attrs}'
    return Departure(depart_s, key, f"{head}>{stops}</trip>" if stops else f"{head}/>")


def _vehicles(rng: np.random.Generator, net: SumoNet, cfg: DemandConfig, end_s: float) -> list[Departure]:
    roads = _road_edges(net)
    out = []
    for k, t in enumerate(_times(rng, cfg.car_rate_per_s, end_s)):
        origin, dest = _trip_ends(rng, net, roads, 200.0)
        vtype = "van" if rng.random() < 0.1 else "car"
        out.append(_trip(t, f"car{k}", vtype, origin, dest, 'departLane="best" departSpeed="max"'))
    for k in range(cfg.bus_count):
        t = _first_half_time_s(rng, end_s)
        origin, dest = _trip_ends(rng, net, roads, 200.0)
        stops = "".join(
            f'<stop lane="{_first_road_lane(net, e)}" endPos="{0.6 * net.lanes[_first_road_lane(net, e)].length_m:.1f}"'
            f' duration="20"/>'
            for e in (origin, dest)
        )
        out.append(_trip(t, f"bus{k}", "bus", origin, dest, 'departPos="0" departLane="best"', stops))
    for k in range(cfg.stopped_vehicle_count):
        t = _first_half_time_s(rng, end_s)
        origin, dest = _trip_ends(rng, net, roads, 150.0)
        lane = _first_road_lane(net, origin)
        duration = float(rng.uniform(*cfg.stop_duration_s))
        stop = f'<stop lane="{lane}" endPos="{0.5 * net.lanes[lane].length_m:.1f}" duration="{duration:.1f}"/>'
        out.append(_trip(t, f"stop{k}", "van", origin, dest, 'departPos="0" departLane="best"', stop))
    bike_roads = (
        sorted({net.lanes[lid].edge_id for lid in net.lanes if net.lanes[lid].kind == LaneKind.BIKE_LANE} & set(roads))
        or roads
    )
    for k, t in enumerate(_times(rng, cfg.bicycle_rate_per_s, end_s)):
        origin, dest = _trip_ends(rng, net, bike_roads, 150.0)
        out.append(_trip(t, f"bike{k}", "bike", origin, dest, 'departLane="best"'))
    return out


def _parking(rng: np.random.Generator, net: SumoNet, cfg: DemandConfig) -> tuple[list[str], list[Departure]]:
    """On-street parking areas (additional XML lines) and the cars parked in them from the start."""
    areas, parked = [], []
    for e in _road_edges(net):
        lane = _first_road_lane(net, e)
        length = net.lanes[lane].length_m
        if length < 40.0 or rng.random() >= cfg.parking_edge_fraction:
            continue
        capacity = max(1, int((length - 20.0) / 6.5))
        area = f"pa_{e}"
        areas.append(
            f'  <parkingArea id="{area}" lane="{lane}" startPos="10.0" endPos="{length - 10.0:.1f}" '
            f'roadsideCapacity="{capacity}" width="2.2"/>'
        )
        count = min(capacity, int(rng.poisson(cfg.parked_per_edge)))
        for k in range(count):
            t = round(0.5 + 2.0 * k, 1)
            vid = f"park_{e}_{k}"
            parked.append(
                Departure(
                    t,
                    vid,
                    f'  <vehicle id="{_ID}" type="car" depart="{t:.1f}" departPos="0"><route edges="{e}"/>'
                    f'<stop parkingArea="{area}" duration="100000"/></vehicle>',
                )
            )
    return areas, parked


def _walk_edges(net: SumoNet) -> list[str]:
    return sorted(
        eid for eid, e in net.edges.items() if e.function == "normal" and _sidewalk_lane(net, eid) is not None
    )


def _person(pid: str, ptype: str, t: float, plan: str, depart_pos: float) -> Departure:
    return Departure(
        t, pid, f'  <person id="{_ID}" type="{ptype}" depart="{t:.1f}" departPos="{depart_pos:.1f}">{plan}</person>'
    )


def _errand(
    rng: np.random.Generator, net: SumoNet, walks: list[str], reverse: dict[str, str], origin: str, cfg: DemandConfig
) -> str:
    """A walk plan of 2–4 stages, each to the opposite sidewalk (a street crossing) or to a sidewalk further away."""
    stages, current = [], origin
    for _ in range(int(rng.integers(2, 5))):
        opposite = reverse.get(current)
        if opposite is not None and rng.random() < cfg.street_crosser_fraction:
            dest = opposite
        else:
            dest = _pick_far(rng, net, walks, current, 80.0)
        arrival = float(rng.uniform(0.1, 0.9) * net.lanes[_sidewalk_lane(net, dest)].length_m)
        stages.append(f'<walk from="{current}" to="{dest}" arrivalPos="{arrival:.1f}"/>')
        current = dest
    return "".join(stages)


def _pedestrians(rng: np.random.Generator, net: SumoNet, cfg: DemandConfig, end_s: float) -> list[Departure]:
    walks = _walk_edges(net)
    ends = {(net.edges[e].from_node, net.edges[e].to_node): e for e in walks}
    reverse = {e: ends[(b, a)] for (a, b), e in ends.items() if (b, a) in ends}
    n_prefill = round(cfg.pedestrian_rate_per_s * cfg.pedestrian_prefill_s)
    times = np.concatenate(
        [np.round(rng.uniform(0.0, 3.0, size=n_prefill), 1), _times(rng, cfg.pedestrian_rate_per_s, end_s)]
    )
    out = []
    for k, t in enumerate(times):
        origin = walks[int(rng.integers(len(walks)))]
        length = net.lanes[_sidewalk_lane(net, origin)].length_m
        pos = float(rng.uniform(0.1, 0.9) * length)
        u = rng.random()
        if u < cfg.curb_stander_fraction:
            # to the kerb at the block's end, wait, walk back: beside a crossing without using it
            kerb = max(length - 1.0, 0.0)
            back = float(rng.uniform(0.0, 0.3) * length)
            lane = _sidewalk_lane(net, origin)
            stop_s = float(rng.uniform(*cfg.curb_stop_s))
            plan = (
                f'<walk edges="{origin}" arrivalPos="{kerb:.1f}"/>'
                f'<stop lane="{lane}" endPos="{kerb:.1f}" duration="{stop_s:.1f}"/>'
                f'<walk edges="{origin}" arrivalPos="{back:.1f}"/>'
            )
            out.append(_person(f"curb{k}", "ped_law", float(t), plan, min(pos, kerb)))
            continue
        ptype = "ped_risky" if u < cfg.curb_stander_fraction + cfg.risky_fraction else "ped_law"
        plan = _errand(rng, net, walks, reverse, origin, cfg)
        size = int(rng.integers(2, 5)) if rng.random() < cfg.group_fraction else 1
        for g in range(size):
            pid = f"ped{k}" if size == 1 else f"grp{k}_{g}"
            dt = float(rng.uniform(0.0, 0.8)) if g else 0.0
            offset = float(np.clip(pos + rng.uniform(-1.5, 1.5) * (g > 0), 0.1, length - 0.1))
            out.append(_person(pid, ptype, round(float(t) + dt, 1), plan, offset))
    return out


def write_demand(
    rng: np.random.Generator, net: SumoNet, cfg: DemandConfig, end_s: float, out_dir: Path
) -> tuple[Path, Path]:
    """Draw a scene's demand and write ``routes.rou.xml`` and ``parking.add.xml``.

    Args:
        rng: The scene's demand generator.
        net: The parsed simulation network.
        cfg: Demand parameters.
        end_s: Last departure time, s.
        out_dir: Where to write.

    Returns:
        ``(routes_path, additional_path)``.
    """
    areas, parked = _parking(rng, net, cfg)
    items = _vehicles(rng, net, cfg, end_s) + parked + _pedestrians(rng, net, cfg, end_s)
    items.sort(key=lambda d: (d.depart_s, d.key))
    # neutral ids in departure order: an id must not reveal a road user's behaviour type
    counters = {"v": 0, "p": 0}
    lines = []
    for d in items:
        prefix = "p" if d.xml.lstrip().startswith("<person") else "v"
        lines.append(d.xml.replace(_ID, f"{prefix}{counters[prefix]}", 1))
        counters[prefix] += 1
    vtypes = [f'  <vType id="{vid}" {attrs}/>' for vid, attrs in VEHICLE_TYPES.items()]
    routes = out_dir / "routes.rou.xml"
    routes.write_text("<routes>\n" + "\n".join(vtypes + lines) + "\n</routes>\n")
    additional = out_dir / "parking.add.xml"
    additional.write_text("<additional>\n" + "\n".join(areas) + "\n</additional>\n")
    return routes, additional
