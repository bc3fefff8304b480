"""Zenoh end-to-end latency of ``graphsim-stream``: publish a tracks frame -> its prediction received.

:func:`bench_zenoh_latency` starts ``graphsim-stream`` as a subprocess (as deployed: its own
process, its own GIL) listening on a free loopback port, publishes synthetic frames at a fixed
rate from this process and times, per frame, ``put`` to the matching ``CrossingPredictions``
arriving on this process's subscriber (one clock, no synchronisation error). Every frame must
be answered; the JSON says how many were not.

``--ros2`` runs ``graphsim-stream --ros2`` instead (one vehicle: a ROS 2 domain is one) on the
Lanelet2 form of the same map, and publishes the same frames as CDR on their rmw_zenoh keys: per
frame its ``nav_msgs/Odometry`` (the ego) and then its Autoware ``TrackedObjects``, timed from the
tracks ``put``; answers are CDR ``graphsim_msgs/CrossingPredictions`` (rmw_zenoh's attachment, so no
server timing split).

The scenes are those of the other runtime benchmarks (``graphsim.tools.bench.scenes``: an ego on
a road grid, pedestrians all visible in every frame, the other objects vehicles and bicycles), so
every pedestrian gets a prediction once its window is full; the first 5 frames (no full window
yet) are left out of the latency.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.common.timing import percentiles
from graphsim.runtime.io.zenoh_keys import (
    STATUS,
    ServerTiming,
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
    Ros2Wire,
    Wire,
    arrival_phases_s,
    cpu_ms_per_frame,
    send_frames,
    stream_cpu_s,
    wait_for_answers,
    wait_for_stream,
)


def stop_stream(proc: subprocess.Popen, timeout_s: float = 20.0) -> int:
    """SIGTERM a ``graphsim-stream`` subprocess, SIGKILL it if it has not exited after ``timeout_s``; its exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def stream_command(
    port: int,
    prefix: str,
    map_path: Path,
    model_path: str | Path | None,
    intra_op_threads: int,
    workers: int = 1,
    ros2: bool = False,
) -> list[str]:
    """The ``graphsim-stream`` command line of the bench (listening on loopback; ``ros2``: ``--ros2``,
    ``map_path`` a Lanelet2 ``.osm``)."""
    cmd = [
        sys.executable,
        "-m",
        "graphsim.runtime.apps.stream_cli",
        "--listen",
        f"tcp/127.0.0.1:{port}",
        "--no-multicast-scouting",
        "--no-gossip",
        "--prefix",
        prefix,
        "--map",
        str(map_path),
        "--intra-op-threads",
        str(intra_op_threads),
        "--workers",
        str(workers),
        "--timing-attachment",
    ]
    if ros2:
        cmd.append("--ros2")
    if model_path is not None:
        cmd += ["--model", str(model_path)]
    return cmd


def _write_map(folder: Path, ros2: bool) -> Path:
    """The bench map in ``folder``: a ``graphsim.v1`` LaneMap file, or its Lanelet2 form for ``ros2``."""
    if ros2:
        from graphsim.runtime.ros2.lanelet2 import write_lanelet2

        return write_lanelet2(grid_lane_map(), folder / "map.osm")
    map_path = folder / "map.pb"
    map_path.write_bytes(grid_lane_map().SerializeToString())
    return map_path


def bench_zenoh_latency(
    model_path: str | Path | None = None,
    *,
    rate_hz: float = 10.0,
    duration_s: float = 20.0,
    vehicles: int = 1,
    pedestrians: int = 20,
    objects: int = 100,
    intra_op_threads: int = 1,
    workers: int = 1,
    prefix: str = "graphsim-bench",
    answer_timeout_s: float = 5.0,
    startup_timeout_s: float = 60.0,
    return_samples: bool = False,
    ros2: bool = False,
    arrivals: Arrivals = Arrivals.ALIGNED,
    arrival_seed: int = 0,
) -> dict[str, Any]:
    """Time publish -> prediction received through a ``graphsim-stream`` subprocess on loopback.

    Args:
        model_path: ONNX model (``None``: the shipped default).
        rate_hz: Frames per second per vehicle.
        duration_s: Length of the run.
        vehicles: Vehicles publishing at once (each its own scene and key).
        pedestrians: Pedestrians per frame (each gets a prediction once its window is full).
        objects: Objects per frame, ego excluded.
        intra_op_threads: onnxruntime threads of the stream.
        workers: Compute processes of the stream (its ``--workers``).
        prefix: Key prefix (distinct from a production one on the same network).
        answer_timeout_s: How long to wait for the last answers after the last frame.
        startup_timeout_s: How long the stream may take to answer its status queryable.
        return_samples: Also return every timed latency, in send order, as ``"samples_ms"``.
        ros2: Run ``graphsim-stream --ros2`` and publish the frames as CDR on rmw_zenoh keys
            (one vehicle only).
        arrivals: When in each period the vehicles publish (:class:`~.stream_harness.Arrivals`:
            all at once, or each at its own phase drawn with ``arrival_seed``).

    Returns:
        ``{"rate_hz", "vehicles", "pedestrians", "objects", "frames_sent", "frames_answered",
        "frames_timed", "latency_ms": {"median", "p99", "max"}, "server_latency_ms": {"p50",
        "p99"}, "server_stage_ms": {stage: {"p50", "p99"}}, "server_dropped", "send_late_ms",
        "split_ms", "stream_cpu_ms_per_frame", "stream_exit_code", "command", "wire", "arrivals",
        "arrival_seed", "arrival_phases_ms"}``; latencies
        in ms over the frames after the first window; ``split_ms`` per frame from the stream's
        timing attachment (:func:`latency_split`). ``send_late_ms`` (median, p99, max over all
        frames) is how late this process's sleeping publisher thread woke for each frame against
        the ``rate_hz`` schedule: the host's scheduling noise, which no stream code can go below.
        ``stream_cpu_ms_per_frame`` is the stream's CPU while the frames were sent and answered
        per frame sent, in its own process (transport; with ``--workers 1`` the compute too) and
        in its children (the worker processes), from ``/proc`` (``None`` elsewhere).

    Raises:
        GraphsimInputError: The stream did not come up (its stderr is in the message), or ``ros2``
            with more than one vehicle or worker.
    """
    if ros2 and (vehicles != 1 or workers != 1):
        raise GraphsimInputError(f"--ros2: one vehicle and one worker, got {vehicles} and {workers}")
    num_frames = max(1, round(duration_s * rate_hz))
    port = free_tcp_port()
    names = [f"v{i}" for i in range(vehicles)]
    phases_s = arrival_phases_s(names, arrivals, rate_hz, arrival_seed)
    with tempfile.TemporaryDirectory(prefix="graphsim-zbench-") as tmp:
        cmd = stream_command(port, prefix, _write_map(Path(tmp), ros2), model_path, intra_op_threads, workers, ros2)
        stderr_path = Path(tmp) / "stream.stderr"
        with open(stderr_path, "wb") as stderr:
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=stderr, env={**os.environ})
        try:
            result = _run_publisher(
                proc,
                port,
                prefix,
                names,
                num_frames,
                rate_hz,
                pedestrians,
                objects,
                answer_timeout_s,
                startup_timeout_s,
                stderr_path,
                Ros2Wire() if ros2 else ProtobufWire(prefix),
                phases_s,
            )
        finally:
            exit_code = stop_stream(proc)
    result.update(
        stream_exit_code=exit_code,
        command=" ".join(cmd[1:]),
        wire="ros2" if ros2 else "protobuf",
        arrivals=arrivals.value,
        arrival_seed=arrival_seed,
        arrival_phases_ms={v: 1e3 * t for v, t in phases_s.items()},
    )
    if not return_samples:
        del result["samples_ms"]
    return result


def _run_publisher(
    proc: subprocess.Popen,
    port: int,
    prefix: str,
    names: Sequence[str],
    num_frames: int,
    rate_hz: float,
    pedestrians: int,
    objects: int,
    answer_timeout_s: float,
    startup_timeout_s: float,
    stderr_path: Path,
    wire: Wire,
    phases_s: dict[str, float],
) -> dict[str, Any]:
    session = open_session(loopback_settings(port, listen=False))
    sent_ns: dict[tuple[str, int], int] = {}
    answers = AnswerRecorder(wire, names)
    received_ns, server_timing, lock = answers.received_ns, answers.server_timing, answers.lock
    try:
        wait_for_stream(proc, session, prefix, startup_timeout_s, stderr_path)
        subscriber = session.declare_subscriber(wire.answers_key, answers)
        publishers = {v: wire.publishers(session, v) for v in names}
        for pubs in publishers.values():
            for p in pubs:
                wait_for_subscriber(p, 10.0)
        scenes = {
            v: wire.scene(list(synthetic_scene(pedestrians, objects, num_frames, rate_hz=rate_hz, seed=i)))
            for i, v in enumerate(names)
        }
        timestamps = [m.timestamp_ns for m in synthetic_scene(0, 0, num_frames, rate_hz=rate_hz)]
        cpu_start = stream_cpu_s(proc.pid)
        send_late_ms = send_frames(publishers, scenes, timestamps, num_frames, rate_hz, sent_ns, lock, phases_s)
        wait_for_answers(sent_ns, received_ns, lock, answer_timeout_s)
        cpu = cpu_ms_per_frame(cpu_start, stream_cpu_s(proc.pid), len(sent_ns))
        server = query_status(session, f"{prefix}/{STATUS}") or {}
        subscriber.undeclare()
    finally:
        session.close()
    result = _publisher_result(
        rate_hz, names, pedestrians, objects, timestamps, sent_ns, received_ns, server_timing, server, send_late_ms
    )
    return {**result, "stream_cpu_ms_per_frame": cpu}


def _publisher_result(
    rate_hz: float,
    names: Sequence[str],
    pedestrians: int,
    objects: int,
    timestamps: Sequence[int],
    sent_ns: dict[tuple[str, int], int],
    received_ns: dict[tuple[str, int], int],
    server_timing: dict[tuple[str, int], ServerTiming],
    server: dict[str, Any],
    send_late_ms: list[float],
) -> dict[str, Any]:
    """The run's JSON record; latencies over the frames after the first five (warm-up)."""
    warm = set(timestamps[5:])
    timed = [key for key in sent_ns if key in received_ns and key[1] in warm]
    latencies_ms = [(received_ns[key] - sent_ns[key]) / 1e6 for key in timed]
    return {
        "rate_hz": rate_hz,
        "vehicles": len(names),
        "pedestrians": pedestrians,
        "objects": objects,
        "frames_sent": len(sent_ns),
        "frames_answered": sum(1 for key in sent_ns if key in received_ns),
        "frames_timed": len(latencies_ms),
        "latency_ms": _summary(latencies_ms),
        "server_latency_ms": server.get("latency_ms", {}),
        "server_stage_ms": server.get("stage_ms", {}),
        "server_dropped": server.get("dropped", {}),
        "send_late_ms": _summary(send_late_ms),
        "split_ms": latency_split(
            [(sent_ns[key], server_timing[key], received_ns[key]) for key in timed if key in server_timing]
        ),
        "samples_ms": latencies_ms,
    }


SPLIT_PARTS = ("to_stream", "queue", "compute", "compute_cpu", "publish", "from_stream", "transport", "overhead")


def latency_split(frames: Sequence[tuple[int, ServerTiming, int]]) -> dict[str, Any]:
    """Where the end-to-end latency went, per part: median, p99 and max over frames, ms.

    Args:
        frames: Per frame ``(sent_ns, server timing, received_ns)``, all ``time.monotonic_ns()``
            of this host (the bench and the stream share the clock).

    Returns:
        ``{"frames": n, part: {"median", "p99", "max"}}`` for the parts ``to_stream`` (put ->
        the stream's zenoh callback), ``queue`` (callback -> worker dequeue), ``compute``
        (dequeue -> predictor done: decode, preprocess, inference, encode), ``compute_cpu`` (the
        stream worker thread's CPU time over ``compute``), ``publish`` (predictor
        done -> answer put), ``from_stream`` (answer put -> the bench's callback), ``transport``
        (to + from) and ``overhead`` (end to end minus compute: everything but the predictor).
    """
    parts: dict[str, list[float]] = {name: [] for name in SPLIT_PARTS}
    for sent_ns, t, received_ns in frames:
        to_ms = (t.received_ns - sent_ns) / 1e6
        from_ms = (received_ns - t.published_ns) / 1e6
        compute_ms = (t.computed_ns - t.dequeued_ns) / 1e6
        parts["to_stream"].append(to_ms)
        parts["queue"].append((t.dequeued_ns - t.received_ns) / 1e6)
        parts["compute"].append(compute_ms)
        parts["compute_cpu"].append(t.compute_cpu_ms)
        parts["publish"].append((t.published_ns - t.computed_ns) / 1e6)
        parts["from_stream"].append(from_ms)
        parts["transport"].append(to_ms + from_ms)
        parts["overhead"].append((received_ns - sent_ns) / 1e6 - compute_ms)
    return {"frames": len(frames), **{name: _summary(samples) for name, samples in parts.items()}}


def _summary(samples_ms: Sequence[float]) -> dict[str, float]:
    """``{"median", "p99", "max"}`` of a sample, ms (NaN when empty)."""
    return {**percentiles(samples_ms).to_dict(), "max": max(samples_ms) if samples_ms else float("nan")}


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m graphsim.tools.bench.zenoh_bench``: print the JSON of :func:`bench_zenoh_latency`."""
    parser = argparse.ArgumentParser(prog="python -m graphsim.tools.bench.zenoh_bench", description=__doc__)
    parser.add_argument("--model", help="ONNX file or shipped model name (default, default-int8)")
    parser.add_argument("--rate-hz", type=float, default=10.0)
    parser.add_argument("--duration-s", type=float, default=20.0)
    parser.add_argument("--vehicles", type=int, default=1)
    parser.add_argument("--pedestrians", type=int, default=20)
    parser.add_argument("--objects", type=int, default=100)
    parser.add_argument("--workers", type=int, default=1, help="compute processes of the stream (its --workers)")
    parser.add_argument(
        "--ros2", action="store_true", help="graphsim-stream --ros2, the frames as CDR on rmw_zenoh keys (one vehicle)"
    )
    parser.add_argument(
        "--arrivals",
        choices=[a.value for a in Arrivals],
        default=Arrivals.ALIGNED.value,
        help="when the vehicles publish in each period: all at once, or each at its own seeded phase",
    )
    parser.add_argument("--arrival-seed", type=int, default=0, help="seed of the independent phases")
    parser.add_argument("--plot", metavar="PNG", help="also plot the latencies (needs matplotlib)")
    args = parser.parse_args(argv)
    result = bench_zenoh_latency(
        args.model,
        rate_hz=args.rate_hz,
        duration_s=args.duration_s,
        vehicles=args.vehicles,
        pedestrians=args.pedestrians,
        objects=args.objects,
        workers=args.workers,
        return_samples=args.plot is not None,
        ros2=args.ros2,
        arrivals=Arrivals(args.arrivals),
        arrival_seed=args.arrival_seed,
    )
    if args.plot is not None:
        from graphsim.tools.bench.plots import plot_latency

        plot_latency(np.asarray(result.pop("samples_ms")), result, args.plot)
    result["machine"] = machine_info()
    result["load_average"] = os.getloadavg()
    print(json.dumps(result, indent=2))
    return 0 if result["frames_answered"] == result["frames_sent"] and result["stream_exit_code"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
