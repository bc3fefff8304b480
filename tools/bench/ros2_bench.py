"""ROS 2 input costs: CDR decode against protobuf decode, and the rmw_zenoh stream against the protobuf one.

``decode``: per (P, N) scene frame, side by side in one loop (same process, same frames,
interleaved so machine load hits all alike), each to the validated graphsim frame the predictor's
state commits: from the graphsim.v1 protobuf bytes (parse + checks); from Autoware ``TrackedObjects``
+ ``Odometry`` CDR as the ROS 2 input runs it (vectorised decode straight to the frame's fields), as it
ran before (through graphsim.v1 protobuf bytes, parsed) and with the reference decoder; and a whole
frame (``VehicleState.update_bytes``: decode, preprocess, inference, encode). The goal is CDR decode
≤ 20 % of the frame.

``stream``: ``graphsim-stream`` subprocesses on loopback, first the protobuf stream
(:func:`graphsim.tools.bench.zenoh_bench.bench_zenoh_latency`), then ``graphsim-stream --ros2`` fed
CDR ``Odometry`` + ``TrackedObjects`` on their rmw_zenoh keys at the same rate and scene, each
timed from ``put`` to the ``CrossingPredictions`` arriving here. Prints lost frames and
latency percentiles of both.

``python -m graphsim.tools.bench.ros2_bench {decode,stream}`` prints JSON.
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

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.common.timing import percentiles
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.inference.state import VehicleState
from graphsim.runtime.io.zenoh_keys import (
    declare_publisher,
    free_tcp_port,
    loopback_settings,
    open_session,
    query_status,
    wait_for_subscriber,
)
from graphsim.runtime.preprocessing.tracks import frame_from_proto, validated_frame
from graphsim.runtime.proto import pb
from graphsim.runtime.ros2 import cdr, convert, types
from graphsim.runtime.ros2.cdr_rows import arrays_of_rows, decode_tracked_objects
from graphsim.runtime.ros2.lanelet2 import read_lanelet2, write_lanelet2
from graphsim.runtime.ros2.options import TOPIC_AUTOWARE_KINEMATIC_STATE, TOPIC_AUTOWARE_TRACKS, TOPIC_ROS2_CROSSING
from graphsim.runtime.ros2.rmw_zenoh import topic_key
from graphsim.tools.bench.machine import machine_info
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene
from graphsim.tools.bench.zenoh_bench import bench_zenoh_latency, stop_stream, wait_for_answers


def _pct(samples_ms: Sequence[float]) -> dict[str, float]:
    p = percentiles(np.asarray(samples_ms, dtype=np.float64))
    return {"median": p.median, "p99": p.p99, "max": float(np.max(samples_ms))}


def _cdr_frames(frames: Sequence[pb.TrackedObjects]) -> list[tuple[bytes, bytes]]:
    return [
        (
            types.serialize(convert.odometry_message(f), types.ODOMETRY),
            types.serialize(convert.tracked_objects_message(f), types.TRACKED_OBJECTS),
        )
        for f in frames
    ]


def bench_decode(
    pedestrians: int = 20, objects: int = 100, frames: int = 300, model: str | None = None
) -> dict[str, Any]:
    """Per frame, ms: the graphsim frame (validated, what the predictor's state commits) from protobuf
    bytes, and from the CDR ``Odometry`` + ``TrackedObjects`` the ROS 2 input receives (the
    stream's direct path, the previous path through graphsim.v1 protobuf bytes, and the reference
    decoder); and the whole frame (``VehicleState.update_bytes``)."""
    scene = list(synthetic_scene(pedestrians, objects, frames, seed=0))
    pb_bytes = [f.SerializeToString() for f in scene]
    ros = _cdr_frames(scene)
    ego = convert.EgoOptions(track_id=scene[0].ego.track_id, length_m=scene[0].ego.length, width_m=scene[0].ego.width)
    state = VehicleState(Predictor(model), grid_lane_map())
    times: dict[str, list[float]] = {k: [] for k in ("protobuf", "cdr", "cdr_via_protobuf", "cdr_reference", "frame")}
    for k in range(frames):
        odom, tracks = ros[k]
        t0 = time.perf_counter()
        msg = pb.TrackedObjects()
        msg.ParseFromString(pb_bytes[k])
        frame_from_proto(msg)
        t1 = time.perf_counter()
        validated_frame(convert.tracks_fields(cdr.decode_tracked_arrays(tracks), cdr.decode_odometry(odom), ego, "b"))
        t2 = time.perf_counter()
        msg = pb.TrackedObjects()
        msg.ParseFromString(
            convert.tracks_pb_bytes(cdr.decode_tracked_arrays(tracks), cdr.decode_odometry(odom), ego, "b")
        )
        frame_from_proto(msg)
        t3 = time.perf_counter()
        reference = arrays_of_rows(*decode_tracked_objects(tracks))
        validated_frame(convert.tracks_fields(reference, cdr.decode_odometry(odom), ego, "b"))
        t4 = time.perf_counter()
        state.update_bytes(pb_bytes[k])
        t5 = time.perf_counter()
        for key, (a, b) in zip(times, ((t0, t1), (t1, t2), (t2, t3), (t3, t4), (t4, t5)), strict=True):
            times[key].append((b - a) * 1e3)
    warm = slice(10, None)  # the first frames have no full window (no inference) and cold caches
    frame = _pct(times["frame"][warm])
    cdr_pct = _pct(times["cdr"][warm])
    return {
        "cpu": machine_info()["cpu_model"],
        "machine": machine_info(),
        "load_average": os.getloadavg(),
        "pedestrians": pedestrians,
        "objects": objects,
        "frames": frames,
        "protobuf_decode_ms": _pct(times["protobuf"][warm]),
        "cdr_decode_ms": cdr_pct,
        "cdr_via_protobuf_decode_ms": _pct(times["cdr_via_protobuf"][warm]),
        "cdr_reference_decode_ms": _pct(times["cdr_reference"][warm]),
        "frame_ms": frame,
        "cdr_decode_share_of_frame": cdr_pct["median"] / frame["median"],
        "payload_bytes": {"protobuf": len(pb_bytes[-1]), "cdr": len(ros[-1][1]) + len(ros[-1][0])},
    }


def _stream_cmd(osm: Path, port: int, model: str | None) -> list[str]:
    """The ``graphsim-stream --ros2`` command line, listening on loopback ``port`` only."""
    cmd = [
        sys.executable,
        "-m",
        "graphsim.runtime.apps.stream_cli",
        "--ros2",
        "--map",
        str(osm),
        "--listen",
        f"tcp/127.0.0.1:{port}",
        "--no-multicast-scouting",
        "--no-gossip",
        "--prefix",
        "graphsim-bench",
    ]
    if model is not None:
        cmd += ["--model", model]
    return cmd


def _wait_started(proc: subprocess.Popen, session: Any, startup_timeout_s: float, stderr_path: Path) -> None:
    """Poll the stream's status key until it answers; refuse a stream that exits or stays silent."""
    deadline = time.monotonic() + startup_timeout_s
    while query_status(session, "graphsim-bench/status", timeout_s=0.5) is None:
        if proc.poll() is not None or time.monotonic() > deadline:
            raise GraphsimInputError(f"graphsim-stream --ros2 did not start: {stderr_path.read_text()}")


def _send_paced(
    ros: Sequence[tuple[bytes, bytes]],
    timestamps_ns: Sequence[int],
    rate_hz: float,
    odom_pub: Any,
    tracks_pub: Any,
    sent: dict[int, int],
    lock: threading.Lock,
) -> None:
    """Put each (odometry, tracks) CDR pair at k / ``rate_hz`` s, recording tracks send times in ``sent``."""
    period_s, start_s = 1.0 / rate_hz, time.perf_counter()
    for k, (odom, tracks) in enumerate(ros):
        delay = start_s + k * period_s - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        odom_pub.put(odom)
        with lock:
            sent[timestamps_ns[k]] = time.monotonic_ns()
        tracks_pub.put(tracks)


def bench_ros2_stream(
    rate_hz: float = 10.0,
    duration_s: float = 60.0,
    pedestrians: int = 20,
    objects: int = 100,
    model: str | None = None,
    startup_timeout_s: float = 60.0,
) -> dict[str, Any]:
    """Lost frames and put → answer latency of ``graphsim-stream --ros2`` on loopback."""
    n = max(1, round(duration_s * rate_hz))
    scene = list(synthetic_scene(pedestrians, objects, n, rate_hz=rate_hz, seed=0))
    ros = _cdr_frames(scene)
    port = free_tcp_port()
    sent: dict[int, int] = {}
    received: dict[int, int] = {}
    lock = threading.Lock()
    with tempfile.TemporaryDirectory(prefix="graphsim-ros2bench-") as tmp:
        osm = write_lanelet2(grid_lane_map(), Path(tmp) / "map.osm")
        read_lanelet2(osm)  # fail here, not in the subprocess
        cmd = _stream_cmd(osm, port, model)
        stderr_path = Path(tmp) / "stream.stderr"
        with open(stderr_path, "wb") as stderr:
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=stderr, env={**os.environ})
        session = open_session(loopback_settings(port, listen=False))
        try:
            _wait_started(proc, session, startup_timeout_s, stderr_path)

            def on_answer(sample: Any) -> None:
                now = time.monotonic_ns()
                data = sample.payload.to_bytes()
                sec, nanosec = np.frombuffer(data, dtype="<i4", count=2, offset=4)
                with lock:
                    received[int(sec) * 1_000_000_000 + int(nanosec) % (1 << 32)] = now

            h = types.type_hash
            sub = session.declare_subscriber(
                topic_key(0, TOPIC_ROS2_CROSSING, types.CROSSING_PREDICTIONS, h(types.CROSSING_PREDICTIONS)), on_answer
            )
            odom_pub = declare_publisher(
                session, topic_key(0, TOPIC_AUTOWARE_KINEMATIC_STATE, types.ODOMETRY, h(types.ODOMETRY))
            )
            tracks_pub = declare_publisher(
                session, topic_key(0, TOPIC_AUTOWARE_TRACKS, types.TRACKED_OBJECTS, h(types.TRACKED_OBJECTS))
            )
            wait_for_subscriber(odom_pub, 10.0)
            wait_for_subscriber(tracks_pub, 10.0)
            time.sleep(0.5)
            _send_paced(ros, [f.timestamp_ns for f in scene], rate_hz, odom_pub, tracks_pub, sent, lock)
            wait_for_answers(sent, received, lock, 5.0)
            server = query_status(session, "graphsim-bench/status") or {}
            sub.undeclare()
        finally:
            session.close()
            exit_code = stop_stream(proc)
    warm = {f.timestamp_ns for f in scene[5:]}
    lat = [(received[t] - sent[t]) / 1e6 for t in sent if t in received and t in warm]
    return {
        "frames_sent": len(sent),
        "frames_answered": sum(1 for t in sent if t in received),
        "latency_ms": _pct(lat) if lat else {},
        "server_dropped": server.get("dropped", {}),
        "server_stage_ms": server.get("stage_ms", {}),
        "stream_exit_code": exit_code,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Print the JSON of one benchmark."""
    parser = argparse.ArgumentParser(prog="python -m graphsim.tools.bench.ros2_bench", description=__doc__)
    parser.add_argument("benchmark", choices=("decode", "stream"))
    parser.add_argument("--pedestrians", type=int, default=20)
    parser.add_argument("--objects", type=int, default=100)
    parser.add_argument("--frames", type=int, default=300, help="decode: frames (> 10: the first 10 warm up)")
    parser.add_argument("--duration-s", type=float, default=60.0, help="stream: seconds at --rate-hz")
    parser.add_argument("--rate-hz", type=float, default=10.0)
    parser.add_argument("--model", default=None)
    args = parser.parse_args(argv)
    if args.frames <= 10:
        parser.error(f"--frames must be > 10 (the first 10 frames warm up and are not timed), got {args.frames}")
    if args.benchmark == "decode":
        print(json.dumps(bench_decode(args.pedestrians, args.objects, args.frames, args.model), indent=2))
        return 0
    common = {
        "rate_hz": args.rate_hz,
        "duration_s": args.duration_s,
        "pedestrians": args.pedestrians,
        "objects": args.objects,
    }
    load_before = os.getloadavg()
    protobuf = bench_zenoh_latency(args.model, **common)
    ros2 = bench_ros2_stream(model=args.model, **common)
    out = {
        "cpu": machine_info()["cpu_model"],
        "machine": machine_info(),
        "load_average": {"before": load_before, "after": os.getloadavg()},
        **common,
        "protobuf": {k: protobuf[k] for k in ("frames_sent", "frames_answered", "latency_ms", "server_dropped")},
        "ros2": ros2,
        "frames_lost": {
            "protobuf": protobuf["frames_sent"] - protobuf["frames_answered"],
            "ros2": ros2["frames_sent"] - ros2["frames_answered"],
        },
        "p99_difference_ms": ros2["latency_ms"].get("p99", float("nan")) - protobuf["latency_ms"]["p99"],
    }
    print(json.dumps(out, indent=2))
    return 0 if out["frames_lost"]["ros2"] == 0 and ros2["stream_exit_code"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
