"""Step one SUMO scenario in-process with libsumo at 0.1 s and stream one log per ego vehicle.

Every step reads all road users through libsumo subscriptions and converts them to graphsim's
conventions (box centre, yaw: :mod:`graphsim.tools.sim.world`), and hands each active ego what it
perceives; each ego's :class:`EgoRecorder` writes its frame to its own
:class:`~graphsim.runtime.io.mcap_log.LogWriter` at once, so memory depends on the number of road
users, not on simulated time. Teleported vehicles are dropped from then on (an ego that teleports
ends its log); collisions are counted.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError, require_extra
from graphsim.runtime.io.dataset_manifest import label_counts
from graphsim.runtime.io.mcap_log import LogWriter
from graphsim.runtime.preprocessing.protocol import ProtocolConfig
from graphsim.runtime.proto import pb
from graphsim.tools.dataset.labeling import in_front_view
from graphsim.tools.sim.config import STEP_LENGTH_S, LabelConfig, PerceptionConfig
from graphsim.tools.sim.labels import CrossingLabeler
from graphsim.tools.sim.perception import Perception
from graphsim.tools.sim.sumonet import SumoNet
from graphsim.tools.sim.world import Catalogue, World, snapshot_world, tracked_objects

# SUMO options every recording sets (besides step length, seed and end time): collisions are
# warned about and counted instead of teleporting the colliders, and checked at junctions too
RECORDING_OPTIONS = ("--collision.action", "warn", "--collision.check-junctions", "true")


@dataclass(frozen=True)
class RunSpec:
    """One SUMO run.

    Attributes:
        sumo_args: Arguments after the binary name (network, routes, additional files, ...).
        begin_s: Simulation time when recording starts (egos depart at or after it).
        end_s: Simulation time when recording stops.
        max_egos: Most egos recorded.
        ego_min_route_m: Shortest route an ego may have.
        ego_min_frames: Logs shorter than this are discarded (counted in the result).
        seed: Seeds SUMO and the per-ego perception generators.
        log_dir: Where ego logs go.
        log_prefix: File name prefix of this run's logs.
        perception: Perception options.
        labels: Label options.
        ego_min_crossings: An ego's route must pass at least this many pedestrian crossings
            (crossings over its route's edges, signalised or not; 0: any route).
    """

    sumo_args: tuple[str, ...]
    begin_s: float
    end_s: float
    max_egos: int
    ego_min_route_m: float
    ego_min_frames: int
    seed: int
    log_dir: Path
    log_prefix: str
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    labels: LabelConfig = field(default_factory=LabelConfig)
    ego_min_crossings: int = 0

    def __post_init__(self) -> None:
        if self.ego_min_crossings < 0:
            raise GraphsimInputError(f"invalid run: ego_min_crossings {self.ego_min_crossings} < 0")
        if not self.end_s > self.begin_s >= 0 or self.max_egos < 1:
            raise GraphsimInputError(f"invalid run: begin {self.begin_s} s, end {self.end_s} s, {self.max_egos} egos")


@dataclass(frozen=True)
class LogSummary:
    """Counts of one written ego log (the manifest's per-log record; the converters' count names).

    Attributes:
        file: Log file name.
        ego_id: The ego's track id.
        frames: Tracks frames.
        start_ns: First frame's time, ns.
        end_ns: Last frame's time, ns.
        pedestrians: Pedestrian tracks reported in the log.
        labelled_pedestrians: Those with a label (they entered the front view).
        crossing_pedestrians: Labelled crossing.
        positive_windows: Windows of crossing pedestrians under the protocol.
        negative_windows: Windows of the other labelled pedestrians.
    """

    file: str
    ego_id: str
    frames: int
    start_ns: int
    end_ns: int
    pedestrians: int
    labelled_pedestrians: int
    crossing_pedestrians: int
    positive_windows: int
    negative_windows: int


@dataclass(frozen=True)
class RunResult:
    """What one run produced."""

    logs: tuple[LogSummary, ...]
    collisions: int
    teleports: int
    discarded_short_logs: int


# (ego sumo id, sumo edge, position on it) -> driving distance along the ego's route, m (< 0: not on it)
DistanceFn = Callable[[str, str, float], float]


class EgoRecorder:
    """Streams one ego's perceived frames to its log and accumulates its labels."""

    def __init__(
        self, path: Path, ego_sumo_id: str, lane_map: pb.LaneMap, net: SumoNet, spec: RunSpec, ego_index: int
    ) -> None:
        self.path = path
        self.ego_sumo_id = ego_sumo_id
        self.ego_track_id = f"veh:{ego_sumo_id}"
        self._net = net
        self._spec = spec
        self._lane_map = lane_map
        self._writer = LogWriter(path, metadata={"ego": self.ego_track_id, "generator": "graphsim sim"})
        self._perception = Perception(spec.perception, np.random.default_rng([spec.seed, ego_index, 7]))
        self._labeler = CrossingLabeler()
        self._timestamps_ns: list[int] = []
        # per pedestrian, the frame runs [first, last] it was reported in: grows with dropouts, not with time
        self._present: dict[str, list[list[int]]] = {}

    def _on_route_ahead(self, road: str, lane_pos_m: float, distance: DistanceFn) -> bool:
        """Whether the carriageway edge or crossing ``road`` lies on the ego's route 0–50 m ahead."""
        edge = self._net.edges[road]
        limit = self._spec.labels.route_ahead_m
        if edge.function == "normal":
            return 0.0 <= distance(self.ego_sumo_id, road, lane_pos_m) <= limit
        junction = self._net.crossing_junction(road)
        for crossed in edge.crossing_edges:
            e = self._net.edges.get(crossed)
            if e is None:
                continue
            # the crossing lies at the end of an edge entering its junction, at the start of one leaving it
            pos = self._net.lanes[e.lane_ids[0]].length_m if e.to_node == junction else 0.0
            if 0.0 <= distance(self.ego_sumo_id, crossed, pos) <= limit:
                return True
        return False

    def record(self, world: World, ego_row: int, distance: DistanceFn) -> None:
        """Perceive, write and label one frame."""
        t_ns = world.timestamp_ns
        if not self._timestamps_ns:
            self._writer.write_map(self._lane_map, t_ns)
        frame_index = len(self._timestamps_ns)
        self._timestamps_ns.append(t_ns)
        ego_xy = world.xy_m[ego_row]
        others = self._perception.in_range(ego_xy, world.xy_m)
        others[ego_row] = False
        idx = np.flatnonzero(others)
        kept, observed = self._perception.observe([world.track_ids[i] for i in idx], world.xy_m[idx])
        msg = pb.TrackedObjects(timestamp_ns=t_ns, frame_id="map")
        ego_rows = np.array([ego_row])
        msg.ego.CopyFrom(tracked_objects(world, ego_rows, world.xy_m[ego_rows])[0])
        shown = idx[kept]
        msg.objects.extend(tracked_objects(world, shown, observed[kept]))
        for i in shown[world.category[shown] == pb.PEDESTRIAN].tolist():
            runs = self._present.setdefault(world.track_ids[i], [])
            if runs and runs[-1][1] == frame_index - 1:
                runs[-1][1] = frame_index
            else:
                runs.append([frame_index, frame_index])
        self._writer.write_tracks(msg)
        peds = idx[world.category[idx] == pb.PEDESTRIAN]
        if len(peds):
            view = self._spec.labels
            fv = in_front_view(
                ego_xy, float(world.yaw_rad[ego_row]), world.xy_m[peds], view.front_view_half_angle_deg,
                view.front_view_range_m,
            )  # fmt: skip
            road_edges = self._net.pedestrian_road_edges
            for k, i in enumerate(peds):
                road = world.road_id[i]
                on_road = road in road_edges
                ahead = bool(fv[k]) and on_road and self._on_route_ahead(road, float(world.lane_pos_m[i]), distance)
                self._labeler.update(t_ns, world.track_ids[i], bool(fv[k]), on_road, ahead)

    def finish(self, protocol: ProtocolConfig) -> LogSummary | None:
        """Write the labels (at the last frame's time), close the log and count its windows.

        Returns ``None`` (and deletes the log) when it is shorter than ``ego_min_frames``.
        """
        if len(self._timestamps_ns) < self._spec.ego_min_frames:
            self._writer.abort()
            return None
        labels = self._labeler.labels()
        self._writer.write_labels(labels, self._timestamps_ns[-1])
        self._writer.close()
        ts = np.asarray(self._timestamps_ns, dtype=np.int64)
        return LogSummary(
            file=self.path.name,
            ego_id=self.ego_track_id,
            frames=len(ts),
            start_ns=int(ts[0]),
            end_ns=int(ts[-1]),
            pedestrians=len(self._present),
            **label_counts(ts, labels.pedestrians, self._presence, protocol),
        )

    def _presence(self, track_id: str) -> np.ndarray:
        """(F,) bool: frames of this log in which ``track_id`` was reported."""
        present = np.zeros(len(self._timestamps_ns), dtype=bool)
        for first, last in self._present.get(track_id, []):
            present[first : last + 1] = True
        return present

    def abort(self) -> None:
        """Discard the partial log (on an error)."""
        self._writer.abort()


def load_libsumo() -> ModuleType:
    """Import libsumo (extra ``sim``); its import-time notices go to stderr so stdout stays machine-readable."""
    require_extra("libsumo", "sim")
    with contextlib.redirect_stdout(sys.stderr):
        import libsumo
    return libsumo


def _ego_slots(spec: RunSpec) -> list[float]:
    """Times from which the k-th ego may be chosen: spread over the first 60 % of the recording."""
    span = 0.6 * (spec.end_s - spec.begin_s)
    return [spec.begin_s + k * span / spec.max_egos for k in range(spec.max_egos)]


def _sumo_args(spec: RunSpec) -> list[str]:
    """The SUMO command line of a run (fixed step, seed and end; recording options)."""
    return [
        "sumo",
        *spec.sumo_args,
        "--step-length", f"{STEP_LENGTH_S}",
        "--seed", str(spec.seed),
        "--end", f"{spec.end_s}",
        "--no-step-log", "true",
        "--no-warnings", "true",
        *RECORDING_OPTIONS,
    ]  # fmt: skip


def _is_ego_candidate(
    traci: ModuleType,
    vid: str,
    spec: RunSpec,
    chosen: int,
    slots: Sequence[float],
    now_s: float,
    edge_length_m: dict[str, float],
    crossings_over: dict[str, int],
) -> bool:
    """Whether a just departed vehicle becomes the next ego: a free slot that has opened, a
    passenger car, and a route long enough and over enough crossings."""
    return (
        chosen < spec.max_egos
        and now_s >= slots[chosen]
        and traci.vehicle.getVehicleClass(vid) == "passenger"
        and sum(edge_length_m.get(e, 0.0) for e in traci.vehicle.getRoute(vid)) >= spec.ego_min_route_m
        and (
            spec.ego_min_crossings == 0
            or sum(crossings_over.get(e, 0) for e in traci.vehicle.getRoute(vid)) >= spec.ego_min_crossings
        )
    )


def _simulate(
    traci: ModuleType,
    tc: ModuleType,
    spec: RunSpec,
    net: SumoNet,
    lane_map: pb.LaneMap,
    egos: dict[str, EgoRecorder],
    close: Callable[[str], None],
    progress: Callable[[int], None] | None,
) -> tuple[int, int]:
    """Step the started simulation to its end, opening ego recorders in ``egos`` and calling
    ``close`` on each ego that teleports or arrives.

    Returns:
        (teleports, collisions counted once per pair).
    """
    veh_vars = [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED]
    ped_vars = [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_ROAD_ID, tc.VAR_LANEPOSITION, tc.VAR_VEHICLE]
    catalogue = Catalogue(traci)
    static: dict[str, tuple[int, float, float, float]] = {}
    dropped: set[str] = set()
    slots = _ego_slots(spec)
    chosen = 0
    teleports = 0
    collided: set[tuple[str, str]] = set()
    edge_length = {eid: net.lanes[e.lane_ids[0]].length_m for eid, e in net.edges.items() if e.lane_ids}
    crossings_over = route_crossing_counts(net)

    def distance(ego: str, edge: str, pos: float) -> float:
        return float(traci.vehicle.getDrivingDistance(ego, edge, pos))

    while True:
        traci.simulationStep()
        now_s = round(traci.simulation.getTime(), 3)
        for vid in traci.simulation.getDepartedIDList():
            traci.vehicle.subscribe(vid, veh_vars)
            static[f"veh:{vid}"] = catalogue.of(traci.vehicle.getTypeID(vid))
            if _is_ego_candidate(traci, vid, spec, chosen, slots, now_s, edge_length, crossings_over):
                path = spec.log_dir / f"{spec.log_prefix}_ego{chosen:02d}.mcap"
                egos[vid] = EgoRecorder(path, vid, lane_map, net, spec, chosen)
                chosen += 1
        for pid in traci.simulation.getDepartedPersonIDList():
            traci.person.subscribe(pid, ped_vars)
            static[f"ped:{pid}"] = catalogue.of(traci.person.getTypeID(pid))
        for vid in traci.simulation.getStartingTeleportIDList():
            teleports += 1
            dropped.add(f"veh:{vid}")
            if vid in egos:
                close(vid)
        # a collision persists over steps; count each pair once (person-person contacts are not collisions)
        collided.update(
            (c.collider, c.victim) for c in traci.simulation.getCollisions() if c.colliderType != "pedestrian"
        )
        for vid in traci.simulation.getArrivedIDList():
            static.pop(f"veh:{vid}", None)
            if vid in egos:
                close(vid)
        if now_s >= spec.begin_s and egos:
            world = snapshot_world(traci, tc, now_s, static, dropped)
            rows = {tid: i for i, tid in enumerate(world.track_ids)}
            for vid in sorted(egos):
                row = rows.get(f"veh:{vid}")
                if row is not None:
                    egos[vid].record(world, row, distance)
        if progress is not None:
            progress(1)
        if now_s >= spec.end_s - 1e-6 or traci.simulation.getMinExpectedNumber() <= 0:
            break
    return teleports, len(collided)


def run_scenario(
    spec: RunSpec,
    net: SumoNet,
    lane_map: pb.LaneMap,
    protocol: ProtocolConfig | None = None,
    progress: Callable[[int], None] | None = None,
) -> RunResult:
    """Run one SUMO scenario and write its ego logs.

    Args:
        spec: The run.
        net: The parsed simulation network (for lane kinds and crossings).
        lane_map: The map written at the start of every log.
        protocol: Window protocol for the per-log counts (default: the paper's).
        progress: Called with 1 after every simulation step.

    Raises:
        GraphsimInputError: SUMO refused the scenario (the message carries its error).
    """
    traci = load_libsumo()
    from libsumo import constants as tc

    protocol = protocol or ProtocolConfig()
    try:
        traci.start(_sumo_args(spec))
    except traci.TraCIException as exc:
        raise GraphsimInputError(f"SUMO refused the scenario ({' '.join(spec.sumo_args)}): {exc}") from exc
    egos: dict[str, EgoRecorder] = {}
    summaries: list[LogSummary] = []
    discarded = 0

    def close(vid: str) -> None:
        nonlocal discarded
        summary = egos.pop(vid).finish(protocol)
        if summary is None:
            discarded += 1
        else:
            summaries.append(summary)

    try:
        teleports, collisions = _simulate(traci, tc, spec, net, lane_map, egos, close, progress)
        for vid in sorted(egos):
            close(vid)
    except BaseException:
        for rec in egos.values():
            rec.abort()
        raise
    finally:
        traci.close()
    summaries.sort(key=lambda s: s.file)
    return RunResult(tuple(summaries), collisions, teleports, discarded)


def route_crossing_counts(net: SumoNet) -> dict[str, int]:
    """Per normal edge, the pedestrian crossings over it (a crossing over both directions counts for each)."""
    out: dict[str, int] = {}
    for e in net.edges.values():
        if e.function == "crossing":
            for crossed in e.crossing_edges:
                out[crossed] = out.get(crossed, 0) + 1
    return out


def sumo_file_args(net: Path, routes: Sequence[Path], additional: Sequence[Path]) -> tuple[str, ...]:
    """SUMO arguments naming a network, route files and additional files."""
    args = ["--net-file", str(net)]
    if routes:
        args += ["--route-files", ",".join(str(p) for p in routes)]
    if additional:
        args += ["--additional-files", ",".join(str(p) for p in additional)]
    return tuple(args)
