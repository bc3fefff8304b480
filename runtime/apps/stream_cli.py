"""``graphsim-stream``: the live zenoh subscriber (a thin wrapper over :mod:`graphsim.runtime.apps.stream`).

Settings come from ``--config FILE`` (a :class:`~graphsim.runtime.apps.stream_config.StreamConfig` as
JSON / YAML) with any flag given on the command line taking precedence. SIGINT and SIGTERM
stop the server cleanly (exit code 0).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType
from typing import Any

from graphsim.runtime.apps.zenoh_args import add_zenoh_arguments, zenoh_overrides
from graphsim.runtime.common.configio import from_dict, load_config, to_dict
from graphsim.runtime.ros2.options import add_rmw_zenoh_arguments

# flag dest -> StreamConfig field (top level)
_CONFIG_FLAGS = {
    "max_payload_bytes": int,
    "max_vehicles": int,
    "max_new_vehicles": int,
    "new_vehicles_per_s": float,
    "idle_eviction_s": float,
    "new_vehicle_idle_s": float,
    "map_query_interval_s": float,
    "min_map_interval_s": float,
    "max_answer_age_ms": float,
    "max_waiting_frames": int,
    "queue_size": int,
    "max_queued_bytes": int,
    "intra_op_threads": int,
}
# flag dest -> (field of StreamConfig.state, type): the flags' names predate the nested config
_STATE_FLAGS = {
    "max_objects_per_frame": ("max_objects_per_frame", int),
    "max_tracks_per_vehicle": ("max_tracks", int),
    "track_idle_timeout_s": ("idle_timeout_s", float),
    "restart_after_backward_s": ("restart_after_backward_s", float),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``graphsim-stream``."""
    parser.add_argument("--config", metavar="FILE", help="StreamConfig JSON / YAML; flags override it")
    parser.add_argument("--model", metavar="ONNX", help="ONNX file or shipped model (default | default-int8)")
    parser.add_argument(
        "--map", metavar="FILE", help="lane map for every vehicle: a LaneMap protobuf file or an mcap log holding one"
    )
    parser.add_argument(
        "--status-every-s", type=float, default=0.0, metavar="S", help="log a status line every S seconds (0: never)"
    )
    parser.add_argument(
        "--timing-attachment",
        action="store_true",
        help="attach the server-side timing of each frame to its answer (for latency benchmarks)",
    )
    parser.add_argument(
        "--answer-policy",
        choices=("newest", "every"),
        help="answer only each vehicle's newest waiting frame (default) or every frame",
    )
    parser.add_argument(
        "--batch-inference",
        action="store_true",
        help="one onnxruntime call per round of waiting vehicles instead of one per vehicle",
    )
    add_zenoh_arguments(parser)
    ros2 = parser.add_argument_group("ROS 2 over rmw_zenoh (docs/ros2.md)")
    ros2.add_argument(
        "--ros2",
        action="store_true",
        help="subscribe Autoware TrackedObjects + Odometry (or /tf) on rmw_zenoh keys, publish "
        "graphsim_msgs/CrossingPredictions (--map is then a Lanelet2 .osm)",
    )
    ros2.add_argument("--ros2-tracks-topic", default=None, metavar="TOPIC", help="Autoware tracks topic")
    add_rmw_zenoh_arguments(ros2)
    ros2.add_argument("--map-origin", metavar="LAT,LON[,ALT]", help="origin of a lat/lon Lanelet2 map")
    ros2.add_argument(
        "--exact-type-hash", action="store_true", help="subscribe only to the shipped definitions' RIHS01 hashes"
    )
    parser.add_argument(
        "--workers",
        type=_workers,
        metavar="N|auto",
        help="compute processes (default 1: rounds on a thread of this process; auto: the CPUs this process "
        "may use); vehicles are shared out by a hash of their id",
    )
    caps = parser.add_argument_group("caps and intervals (StreamConfig fields)")
    flags = {**_CONFIG_FLAGS, **{dest: kind for dest, (_, kind) in _STATE_FLAGS.items()}}
    for dest, kind in flags.items():
        caps.add_argument(
            "--" + dest.replace("_", "-"),
            dest=dest,
            type=kind,
            metavar=_metavar(dest),
        )


def _metavar(dest: str) -> str:
    """A flag's value placeholder from its unit suffix (``_per_s`` is a rate, not seconds)."""
    if dest.endswith("_per_s"):
        return "N"
    return "S" if dest.endswith("_s") else "MS" if dest.endswith("_ms") else "N"


def _workers(text: str) -> int:
    """``--workers``: a count >= 1, or ``auto`` for the CPUs this process may run on."""
    if text == "auto":
        return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--workers must be a count or 'auto', got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"--workers must be >= 1, got {n}")
    return n


def stream_config_from_args(args: argparse.Namespace) -> Any:
    """The :class:`StreamConfig` of a parsed command line."""
    from graphsim.runtime.apps.stream_config import StreamConfig

    base = to_dict(load_config(StreamConfig, args.config) if args.config else StreamConfig())
    base["zenoh"] = zenoh_overrides(args, base["zenoh"])
    if args.prefix is not None:
        base["prefix"] = args.prefix
    if args.timing_attachment:
        base["timing_attachment"] = True
    if args.answer_policy is not None:
        base["answer_policy"] = args.answer_policy
    if args.batch_inference:
        base["batch_inference"] = True
    if args.workers is not None:
        base["workers"] = args.workers
    for dest in _CONFIG_FLAGS:
        if getattr(args, dest) is not None:
            base[dest] = getattr(args, dest)
    for dest, (name, _) in _STATE_FLAGS.items():
        if getattr(args, dest) is not None:
            base["state"][name] = getattr(args, dest)
    return from_dict(StreamConfig, base)


def run(args: argparse.Namespace) -> int:
    """Serve until SIGINT / SIGTERM; 0 on a clean shutdown."""
    from graphsim.runtime.apps.stream import StreamServer, serve
    from graphsim.runtime.inference.predictor import Predictor
    from graphsim.runtime.io.mcap_log import load_map

    logging.basicConfig(level=logging.INFO, format="%(asctime)s graphsim-stream %(levelname)s %(message)s")
    config = stream_config_from_args(args)
    predictor = Predictor(args.model, intra_op_threads=config.intra_op_threads)
    adapter = None
    if args.ros2:
        from graphsim.runtime.ros2.stream_setup import ros2_adapter_and_map

        adapter, default_map = ros2_adapter_and_map(args)
    else:
        default_map = None if args.map is None else load_map(args.map)
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        logging.getLogger(__name__).info("received %s, shutting down", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    server = StreamServer(config, predictor, default_map, adapter)
    serve(server, stop, status_every_s=args.status_every_s)
    logging.getLogger(__name__).info("stopped cleanly")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``graphsim-stream``."""
    from graphsim.runtime.apps.cli import run_module

    return run_module(
        "graphsim-stream",
        __name__,
        "Crossing predictions over zenoh: subscribe <prefix>/*/tracks, publish <prefix>/<vehicle>/crossing.",
        sys.argv[1:] if argv is None else argv,
    )


if __name__ == "__main__":
    sys.exit(main())
