"""Soak / load probe of ``graphsim-stream`` on loopback: many vehicles, a bursting and a churning neighbour.

Each scenario starts its own ``graphsim-stream`` subprocess (its own process and GIL, as deployed)
on a free loopback port with a fresh ``HOME``, publishes synthetic (pedestrians, objects) frames
from this process and times every frame from ``put`` to its ``CrossingPredictions`` arriving here
(one clock). Scenarios, each ``duration_s`` long:

- ``one``: one vehicle at ``rate_hz`` (the reference p99);
- ``fleet``: ``vehicles`` vehicles at ``rate_hz``;
- ``burst``: ``vehicles - 1`` calm vehicles and one that publishes ``burst_frames`` frames at
  once every second;
- ``churn``: ``vehicles - 1`` calm vehicles and a source publishing one frame under a fresh
  vehicle id every ``1 / churn_hz`` s;
- ``fleet_batched`` (with ``compare_batching``): ``fleet`` with one inference call per round.

``--workers 1,2`` runs every scenario with each worker count (the stream's ``--workers``) back to
back, so the counts compared see the same machine load.

``--arrivals`` says when in each period the calm vehicles publish (:class:`~.stream_harness.Arrivals`):
``aligned`` (the default) all at the same instant, the worst case, where each worker owes all its
vehicles' frames at once; ``independent`` each at its own fixed phase within the period, drawn with
``--arrival-seed`` (recorded in the JSON), as vehicles with their own clocks publish.
``--arrivals aligned,independent`` runs every scenario in both modes, back to back.

Per scenario the JSON gives, over the calm vehicles' frames after their first window: frames
sent, answered, skipped (``stale`` / ``expired`` / dropped, from the stream's own per-vehicle
status) and lost (neither answered nor counted), end-to-end latency percentiles, where that
latency went (``split_ms``: to the stream, queue, compute, publish, back; from the stream's
``--timing-attachment``, see :func:`~graphsim.tools.bench.zenoh_bench.latency_split`), the
stream's CPU per frame sent in its own process and in its worker processes
(``stream_cpu_ms_per_frame``), the vehicles each worker held (``vehicles_per_worker``), the arrival
mode and the calm vehicles' phases (``arrivals``, ``arrival_phases_ms``), and the files the stream
wrote under its ``HOME`` (none expected). ``goals`` checks the stream's targets: no calm frame
lost or expired, fleet p99 within 2x the one-vehicle p99 (or, where compute cannot keep up, only
the newest frames answered and the rest counted), and burst / churn p99 within 20 % of the
fleet's. Loopback only: every session listens on or connects to 127.0.0.1, no scouting.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from graphsim.runtime.common.timing import percentiles
from graphsim.runtime.io.zenoh_keys import (
    CROSSING,
    STATUS,
    declare_publisher,
    free_tcp_port,
    loopback_settings,
    open_session,
    query_status,
    wait_for_subscriber,
)
from graphsim.tools.bench.machine import machine_info
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene
from graphsim.tools.bench.stream_harness import (
    AnswerRecorder,
    Arrivals,
    ProtobufWire,
    arrival_phases_s,
    cpu_ms_per_frame,
    send_frames,
    stream_cpu_s,
    wait_for_stream,
)
from graphsim.tools.bench.zenoh_bench import latency_split, stop_stream

SCENARIOS = ("one", "fleet", "burst", "churn")
_WARM_FRAMES = 5  # frames before a pedestrian's first full window: left out of the latencies
_BURSTER, _CHURN = "burster", "churn"


def _stream_command(port: int, prefix: str, map_path: Path, model: str | None, extra: Sequence[str]) -> list[str]:
    cmd = [sys.executable, "-m", "graphsim.runtime.apps.stream_cli", "--listen", f"tcp/127.0.0.1:{port}"]
    cmd += ["--prefix", prefix, "--map", str(map_path), "--timing-attachment", *extra]
    return cmd + (["--model", model] if model else [])


def run_scenario(
    name: str,
    *,
    vehicles: int,
    rate_hz: float,
    duration_s: float,
    pedestrians: int,
    objects: int,
    burst_frames: int,
    churn_hz: float,
    model: str | None,
    stream_flags: Sequence[str] = (),
    startup_timeout_s: float = 60.0,
    arrivals: Arrivals = Arrivals.ALIGNED,
    arrival_seed: int = 0,
) -> dict[str, Any]:
    """One scenario against a fresh stream subprocess (see the module docstring); the calm vehicles
    publish at the phases of ``arrivals`` (``arrival_seed``: those of ``independent``)."""
    prefix = "graphsim-soak"
    calm = ["v0"] if name == "one" else [f"v{i}" for i in range(vehicles - (name in ("burst", "churn")))]
    num_frames = max(_WARM_FRAMES + 1, round(duration_s * rate_hz))
    phases_s = fleet_phases_s(vehicles, arrivals, rate_hz, arrival_seed)
    wire = ProtobufWire(prefix)
    scenes = {v: wire.scene(synthetic_scene(pedestrians, objects, num_frames, seed=i)) for i, v in enumerate(calm)}
    timestamps = [m.timestamp_ns for m in synthetic_scene(0, 0, num_frames, rate_hz=rate_hz)]
    burst = (
        [m.SerializeToString() for m in synthetic_scene(pedestrians, objects, burst_frames, seed=99)]
        if name == "burst"
        else []
    )
    one_frame = synthetic_scene(pedestrians, objects, 1, seed=98)[0].SerializeToString()
    port = free_tcp_port()
    with tempfile.TemporaryDirectory(prefix="graphsim-soak-") as tmp:
        home = Path(tmp) / "home"
        home.mkdir()
        map_path = Path(tmp) / "map.pb"
        map_path.write_bytes(grid_lane_map().SerializeToString())
        cmd = _stream_command(port, prefix, map_path, model, stream_flags)
        env = {**os.environ, "HOME": str(home)}
        env.pop("ORT_DISABLE_TELEMETRY", None)  # the stream must turn telemetry off by itself
        stderr_path = Path(tmp) / "stream.stderr"
        with open(stderr_path, "wb") as stderr:
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=stderr, env=env)
        sent: dict[tuple[str, int], int] = {}
        answers = AnswerRecorder(wire)
        session = open_session(loopback_settings(port, listen=False))
        try:
            wait_for_stream(proc, session, prefix, startup_timeout_s, stderr_path)
            subscriber = session.declare_subscriber(f"{prefix}/*/{CROSSING}", answers)
            pubs = {v: wire.publishers(session, v) for v in calm}
            burster = declare_publisher(session, f"{prefix}/{_BURSTER}/tracks") if name == "burst" else None
            for p in [*(q for ps in pubs.values() for q in ps), *([burster] if burster else [])]:
                wait_for_subscriber(p, 10.0)
            stop = threading.Event()
            noise = threading.Thread(
                target=_neighbour, args=(name, session, prefix, burster, burst, one_frame, churn_hz, stop), daemon=True
            )
            noise.start()
            cpu_start = stream_cpu_s(proc.pid)
            send_frames(pubs, scenes, timestamps, num_frames, rate_hz, sent, answers.lock, phases_s)
            stop.set()
            noise.join()
            time.sleep(1.0)  # the last answers
            cpu = cpu_ms_per_frame(cpu_start, stream_cpu_s(proc.pid), len(sent))
            per_vehicle = {
                v: query_status(session, f"{prefix}/{v}/{STATUS}", timeout_s=5.0) or {} for v in [*calm, _BURSTER]
            }
            process = query_status(session, f"{prefix}/{STATUS}", timeout_s=5.0) or {}
            subscriber.undeclare()
        finally:
            session.close()
            exit_code = stop_stream(proc)
        home_files = sorted(str(p.relative_to(home)) for p in home.rglob("*"))
    result = _scenario_result(name, calm, timestamps, sent, answers, per_vehicle, process, home_files, exit_code)
    phases_ms = {v: 1e3 * phases_s[v] for v in calm}
    return {**result, "arrivals": arrivals.value, "arrival_phases_ms": phases_ms, "stream_cpu_ms_per_frame": cpu}


def fleet_phases_s(vehicles: int, arrivals: Arrivals, rate_hz: float, seed: int) -> dict[str, float]:
    """The phases of the vehicles ``v0 .. v<vehicles - 1>``, s: a vehicle keeps its phase in every scenario."""
    return arrival_phases_s([f"v{i}" for i in range(vehicles)], arrivals, rate_hz, seed)


def _scenario_result(
    name: str,
    calm: Sequence[str],
    timestamps: Sequence[int],
    sent: dict[tuple[str, int], int],
    answers: AnswerRecorder,
    per_vehicle: dict[str, dict[str, Any]],
    process: dict[str, Any],
    home_files: list[str],
    exit_code: int,
) -> dict[str, Any]:
    """The scenario's JSON record; latencies over the calm vehicles' frames after the warm-up."""
    received, timing = answers.received_ns, answers.server_timing
    warm = set(timestamps[_WARM_FRAMES:])
    timed_keys = [k for k in sent if k in received and k[1] in warm]
    timed = [(received[k] - sent[k]) / 1e6 for k in timed_keys]
    answered = sum(1 for k in sent if k in received)
    skipped = sum(
        s.get("stale", 0) + s.get("expired", 0) + s.get("dropped_total", 0) for v, s in per_vehicle.items() if v in calm
    )
    pct = percentiles(timed)
    return {
        "scenario": name,
        "calm_vehicles": len(calm),
        "frames_sent": len(sent),
        "frames_answered": answered,
        "frames_skipped": skipped,
        "frames_lost": len(sent) - answered - skipped,
        "expired": sum(per_vehicle[v].get("expired", 0) for v in calm),
        "stale": sum(per_vehicle[v].get("stale", 0) for v in calm),
        "latency_ms": {"median": pct.median, "p99": pct.p99, "max": max(timed) if timed else float("nan")},
        "split_ms": latency_split([(sent[k], timing[k], received[k]) for k in timed_keys if k in timing]),
        "neighbour": {k: per_vehicle[_BURSTER].get(k) for k in ("predictions_published", "stale", "dropped")}
        if name == "burst"
        else None,
        "evicted_new_vehicles": process.get("evicted_new_vehicles"),
        "vehicles_per_worker": process.get("vehicles_per_worker"),
        "process_dropped": process.get("dropped", {}),
        "files_written_under_home": home_files,
        "stream_exit_code": exit_code,
    }


def _neighbour(
    name: str,
    session: Any,
    prefix: str,
    burster: Any,
    burst: list[bytes],
    one_frame: bytes,
    churn_hz: float,
    stop: threading.Event,
) -> None:
    """The misbehaving neighbour of the ``burst`` and ``churn`` scenarios (a thread)."""
    k = 0
    while not stop.is_set():
        if name == "burst":
            for data in burst:
                burster.put(data)
            stop.wait(1.0)
        elif name == "churn":
            session.put(f"{prefix}/{_CHURN}{k}/tracks", one_frame)
            k += 1
            stop.wait(1.0 / churn_hz)
        else:
            return


def soak(
    *,
    vehicles: int = 8,
    rate_hz: float = 10.0,
    duration_s: float = 60.0,
    pedestrians: int = 20,
    objects: int = 100,
    burst_frames: int = 300,
    churn_hz: float = 200.0,
    model: str | None = None,
    scenarios: Sequence[str] = SCENARIOS,
    compare_batching: bool = False,
    intra_op_threads: int = 1,
    workers: Sequence[int] = (1,),
    arrivals: Sequence[Arrivals] = (Arrivals.ALIGNED,),
    arrival_seed: int = 0,
) -> dict[str, Any]:
    """Run the scenarios one after the other; the JSON-ready result with the goals checked.

    With several ``workers`` counts each scenario runs once per count, back to back (``one_w1``,
    ``one_w2``, ``fleet_w1``, ...: the same machine load for the counts compared), and the goals
    are checked per count; with several ``arrivals`` modes likewise once per mode (``one_aligned_w1``,
    ``one_independent_w1``, ...; goals per ``aligned_w1``, ...).
    """
    from tqdm import tqdm

    common = {
        "vehicles": vehicles,
        "rate_hz": rate_hz,
        "duration_s": duration_s,
        "pedestrians": pedestrians,
        "objects": objects,
        "burst_frames": burst_frames,
        "churn_hz": churn_hz,
        "model": model,
    }
    groups = [(a, w, group_label(a, w, arrivals, workers)) for a in arrivals for w in workers]
    runs = []
    for s in [*scenarios, *(["fleet_batched"] if compare_batching else [])]:
        for a, w, group in groups:
            flags = ("--intra-op-threads", str(intra_op_threads), "--workers", str(w))
            scenario = "fleet" if s == "fleet_batched" else s
            if s == "fleet_batched":
                flags = (*flags, "--batch-inference")
            runs.append((f"{s}_{group}" if group else s, scenario, flags, a))
    results = {}
    load_start = os.getloadavg()
    for label, scenario, flags, a in tqdm(runs, desc="soak scenarios", unit="scenario"):
        results[label] = run_scenario(scenario, stream_flags=flags, arrivals=a, arrival_seed=arrival_seed, **common)
    phases = {a.value: fleet_phases_s(vehicles, a, rate_hz, arrival_seed) for a in arrivals}
    return {
        "cpu": machine_info()["cpu_model"],
        "machine": machine_info(),
        "cores": os.cpu_count(),
        "intra_op_threads": intra_op_threads,
        "workers": list(workers),
        "arrivals": [a.value for a in arrivals],
        "arrival_seed": arrival_seed,
        "arrival_phases_ms": {a: {v: 1e3 * t for v, t in p.items()} for a, p in phases.items()},
        "load_average_start_end": [load_start, os.getloadavg()],
        **common,
        "scenarios": results,
        "goals": {g: goals(_of_group(results, g)) for _, _, g in groups} if groups[0][2] else goals(results),
    }


def group_label(arrivals: Arrivals, workers: int, all_arrivals: Sequence[Arrivals], all_workers: Sequence[int]) -> str:
    """The suffix of one (arrival mode, worker count)'s runs: the mode where several are run, then
    ``w<count>`` where several counts are (``""``: one of each)."""
    parts = ([arrivals.value] if len(all_arrivals) > 1 else []) + ([f"w{workers}"] if len(all_workers) > 1 else [])
    return "_".join(parts)


def _of_group(results: dict[str, dict[str, Any]], group: str) -> dict[str, dict[str, Any]]:
    """The results of one group (:func:`group_label`), under their scenario names."""
    suffix = f"_{group}"
    return {
        label.removesuffix(suffix): r
        for label, r in results.items()
        if label.endswith(suffix) and label.removesuffix(suffix) in (*SCENARIOS, "fleet_batched")
    }


def goals(results: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The stream's load targets, checked where the scenarios they compare were run."""
    out: dict[str, Any] = {}
    for label, r in results.items():
        out[f"{label}_no_frame_lost"] = r["frames_lost"] == 0
        out[f"{label}_none_expired"] = r["expired"] == 0
        out[f"{label}_nothing_written_under_home"] = r["files_written_under_home"] == []
    one, fleet = results.get("one"), results.get("fleet")
    if one and fleet:
        ratio = fleet["latency_ms"]["p99"] / one["latency_ms"]["p99"]
        out["fleet_p99_over_one_p99"] = ratio
        # Where compute cannot keep up, the goal is that only the newest frames were answered.
        newest_answered = fleet["frames_lost"] == 0 and fleet["stale"] > 0
        out["fleet_p99_within_2x_or_newest_answered"] = ratio <= 2.0 or newest_answered
    for noisy in ("burst", "churn"):
        if fleet and noisy in results:
            change = results[noisy]["latency_ms"]["p99"] / fleet["latency_ms"]["p99"] - 1.0
            out[f"{noisy}_p99_change_vs_fleet"] = change
            out[f"{noisy}_p99_within_20_percent"] = change <= 0.2
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m graphsim.tools.bench.stream_soak``: print the JSON of :func:`soak`; 1 if a goal failed."""
    parser = argparse.ArgumentParser(prog="python -m graphsim.tools.bench.stream_soak", description=__doc__)
    parser.add_argument("--vehicles", type=int, default=8)
    parser.add_argument("--rate-hz", type=float, default=10.0)
    parser.add_argument("--duration-s", type=float, default=60.0, help="per scenario")
    parser.add_argument("--pedestrians", type=int, default=20)
    parser.add_argument("--objects", type=int, default=100)
    parser.add_argument("--burst-frames", type=int, default=300, help="frames the bursting neighbour sends each second")
    parser.add_argument("--churn-hz", type=float, default=200.0, help="fresh vehicle ids per second of the churner")
    parser.add_argument("--model", help="ONNX file or shipped model name")
    parser.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated subset of the scenarios")
    parser.add_argument("--compare-batching", action="store_true", help="also run the fleet with batched inference")
    parser.add_argument("--intra-op-threads", type=int, default=1, help="onnxruntime threads of the stream")
    parser.add_argument(
        "--workers", default="1", help="compute processes of the stream (its --workers); comma-separated: compare"
    )
    parser.add_argument(
        "--arrivals",
        default=Arrivals.ALIGNED.value,
        help="when the calm vehicles publish in each period: aligned (all at once, the worst case) or "
        "independent (each at its own seeded phase); comma-separated: both, back to back",
    )
    parser.add_argument("--arrival-seed", type=int, default=0, help="seed of the independent phases")
    args = parser.parse_args(argv)
    scenarios = [s for s in args.scenarios.split(",") if s]
    unknown = sorted(set(scenarios) - set(SCENARIOS))
    if unknown:
        parser.error(f"unknown scenarios {unknown}")
    modes = [m for m in args.arrivals.split(",") if m]
    known = [a.value for a in Arrivals]
    if not modes or set(modes) - set(known) or len(set(modes)) != len(modes):
        parser.error(f"--arrivals takes distinct modes of {known}, comma-separated; got {args.arrivals!r}")
    result = soak(
        vehicles=args.vehicles,
        rate_hz=args.rate_hz,
        duration_s=args.duration_s,
        pedestrians=args.pedestrians,
        objects=args.objects,
        burst_frames=args.burst_frames,
        churn_hz=args.churn_hz,
        model=args.model,
        scenarios=scenarios,
        compare_batching=args.compare_batching,
        intra_op_threads=args.intra_op_threads,
        workers=[int(w) for w in args.workers.split(",")],
        arrivals=[Arrivals(m) for m in modes],
        arrival_seed=args.arrival_seed,
    )
    print(json.dumps(result, indent=2))
    grouped = len(result["workers"]) > 1 or len(result["arrivals"]) > 1
    flat = {k: v for g in result["goals"].values() for k, v in g.items()} if grouped else result["goals"]
    return 0 if all(v for v in flat.values() if isinstance(v, bool)) else 1


if __name__ == "__main__":
    sys.exit(main())
