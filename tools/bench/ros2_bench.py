"""ROS 2 input costs: CDR decode against protobuf decode, and the rmw_zenoh stream against the protobuf one.

``decode``: per (P, N) scene frame, side by side in one loop (same process, same frames,
interleaved so machine load hits all alike), each to the validated graphsim frame the predictor's
state commits: from the graphsim.v1 protobuf bytes (parse + checks); from Autoware ``TrackedObjects``
+ ``Odometry`` CDR as the ROS 2 input runs it (vectorised decode straight to the frame's fields), as it
ran before (through graphsim.v1 protobuf bytes, parsed) and with the reference decoder; and a whole
frame (``VehicleState.update_bytes``: decode, preprocess, inference, encode). The goal is CDR decode
≤ 20 % of the frame.

``stream``: :func:`graphsim.tools.bench.zenoh_bench.bench_zenoh_latency` twice, back to back: the
protobuf stream, then ``graphsim-stream --ros2`` fed the same scene as CDR ``Odometry`` +
``TrackedObjects`` on their rmw_zenoh keys at the same rate, each timed from ``put`` to the
``CrossingPredictions`` arriving here by the same publisher and subscriber code. Prints lost frames
and latency percentiles of both.

``python -m graphsim.tools.bench.ros2_bench {decode,stream}`` prints JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from graphsim.runtime.common.timing import percentiles
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.inference.state import VehicleState
from graphsim.runtime.preprocessing.tracks import frame_from_proto, validated_frame
from graphsim.runtime.proto import pb
from graphsim.runtime.ros2 import cdr, convert
from graphsim.runtime.ros2.cdr_rows import arrays_of_rows, decode_tracked_objects
from graphsim.tools.bench.machine import machine_info
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene
from graphsim.tools.bench.stream_harness import cdr_frames
from graphsim.tools.bench.zenoh_bench import bench_zenoh_latency


def _pct(samples_ms: Sequence[float]) -> dict[str, float]:
    p = percentiles(np.asarray(samples_ms, dtype=np.float64))
    return {"median": p.median, "p99": p.p99, "max": float(np.max(samples_ms))}


def bench_decode(
    pedestrians: int = 20, objects: int = 100, frames: int = 300, model: str | None = None
) -> dict[str, Any]:
    """Per frame, ms: the graphsim frame (validated, what the predictor's state commits) from protobuf
    bytes, and from the CDR ``Odometry`` + ``TrackedObjects`` the ROS 2 input receives (the
    stream's direct path, the previous path through graphsim.v1 protobuf bytes, and the reference
    decoder); and the whole frame (``VehicleState.update_bytes``)."""
    scene = list(synthetic_scene(pedestrians, objects, frames, seed=0))
    pb_bytes = [f.SerializeToString() for f in scene]
    ros = cdr_frames(scene)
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


_STREAM_KEYS = (
    "frames_sent",
    "frames_answered",
    "latency_ms",
    "server_latency_ms",
    "server_stage_ms",
    "server_dropped",
    "send_late_ms",
    "stream_exit_code",
    "command",
)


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
    ros2 = bench_zenoh_latency(args.model, **common, ros2=True)
    out = {
        "cpu": machine_info()["cpu_model"],
        "machine": machine_info(),
        "load_average": {"before": load_before, "after": os.getloadavg()},
        **common,
        "protobuf": {k: protobuf[k] for k in _STREAM_KEYS},
        "ros2": {k: ros2[k] for k in _STREAM_KEYS},
        "frames_lost": {
            "protobuf": protobuf["frames_sent"] - protobuf["frames_answered"],
            "ros2": ros2["frames_sent"] - ros2["frames_answered"],
        },
        "p50_difference_ms": ros2["latency_ms"]["median"] - protobuf["latency_ms"]["median"],
        "p99_difference_ms": ros2["latency_ms"]["p99"] - protobuf["latency_ms"]["p99"],
    }
    print(json.dumps(out, indent=2))
    return 0 if out["frames_lost"]["ros2"] == 0 and ros2["stream_exit_code"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
