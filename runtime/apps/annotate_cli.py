"""``graphsim annotate IN.mcap... -o OUT``: a thin wrapper over :mod:`graphsim.runtime.apps.annotate`."""

from __future__ import annotations

import argparse
import json
import sys

from graphsim.runtime.apps.annotate_options import AnnotateOptions, BadFramePolicy, Engine, format_summary
from graphsim.runtime.apps.annotate_pool import annotate_many
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.common.shutdown import sigterm_raises
from graphsim.runtime.io.mcap_log import TOPIC_MAP, TOPIC_TRACKS
from graphsim.runtime.ros2.convert import EgoOptions
from graphsim.runtime.ros2.lanelet2 import MapOptions, Projection
from graphsim.runtime.ros2.options import (
    TOPIC_AUTOWARE_TRACKS,
    TOPIC_GRAPHSIM_V1_CROSSING,
    Ros2Options,
    add_bag_ego_arguments,
    parse_origin,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``graphsim annotate``."""
    parser.add_argument("inputs", nargs="+", metavar="IN.mcap", help="logs to annotate")
    parser.add_argument(
        "-o", "--out", required=True, help="output file (one input) or directory (one or several inputs)"
    )
    parser.add_argument("--model", default=None, help="ONNX file or shipped model (default | default-int8)")
    parser.add_argument(
        "--tracks-topic",
        default=None,
        help=f"tracks channel (default {TOPIC_TRACKS}; ROS 2 bags: {TOPIC_AUTOWARE_TRACKS})",
    )
    parser.add_argument("--map-topic", default=TOPIC_MAP, help=f"lane map channel (default {TOPIC_MAP})")
    parser.add_argument(
        "--foxglove", action="store_true", help="also write a foxglove.SceneUpdate channel drawing the predictions"
    )
    parser.add_argument(
        "--skip-bad-frames",
        action="store_true",
        help="give refused tracks frames no prediction and count them, instead of failing the log "
        "(a log whose every tracks frame is refused still fails)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="process pool size (default: one per input, ≤ CPUs); --engine ray: CPUs of the local Ray",
    )
    ros2 = parser.add_argument_group("ROS 2 bags (profile ros2, Autoware tracks; docs/ros2.md)")
    ros2.add_argument("--map", metavar="MAP.osm", help="Lanelet2 map of ROS 2 bags (required for them)")
    ros2.add_argument(
        "--map-projection",
        choices=[p.value for p in Projection],
        default=Projection.AUTO.value,
        help="node coordinates: local_x/local_y tags, or lat/lon on the tangent plane at --map-origin (default auto)",
    )
    ros2.add_argument("--map-origin", metavar="LAT,LON[,ALT]", help="origin of lat/lon maps, degrees (and m)")
    add_bag_ego_arguments(ros2)
    ros2.add_argument("--ego-length", type=float, default=4.5, metavar="M", help="ego box length, m (default 4.5)")
    ros2.add_argument("--ego-width", type=float, default=1.8, metavar="M", help="ego box width, m (default 1.8)")
    ros2.add_argument(
        "--ego-max-age", type=float, default=0.2, metavar="S", help="largest ego pose age at a tracks frame, s"
    )
    ros2.add_argument(
        "--graphsim-v1",
        action="store_true",
        help=f"also write graphsim.v1 protobuf predictions on {TOPIC_GRAPHSIM_V1_CROSSING}",
    )
    parser.add_argument("--threads", type=int, default=1, help="onnxruntime intra-op threads per process")
    parser.add_argument(
        "--engine",
        choices=[e.value for e in Engine],
        default=Engine.PROCESSES.value,
        help="processes: this machine (--workers); ray: one Ray task per log (needs graphsim[fleet])",
    )
    parser.add_argument(
        "--address", default=None, help="--engine ray: an existing Ray cluster (default: start a local Ray)"
    )
    parser.add_argument(
        "--cpus-per-task", type=int, default=1, help="--engine ray: CPUs per log, also its onnxruntime threads"
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="redo every log, also those whose output is finished and current"
    )
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def ros2_options(args: argparse.Namespace) -> Ros2Options | None:
    """The ROS 2 options of a command line (``None`` without ``--map``)."""
    if args.map is None:
        return None
    origin = parse_origin(args.map_origin)
    return Ros2Options(
        map_file=args.map,
        map=MapOptions(projection=Projection(args.map_projection), **origin),
        tracks_topic=args.tracks_topic or TOPIC_AUTOWARE_TRACKS,
        ego_topic=args.ego_topic,
        ego_frame=args.ego_frame,
        ego=EgoOptions(length_m=args.ego_length, width_m=args.ego_width, max_age_s=args.ego_max_age),
        graphsim_v1_topic=TOPIC_GRAPHSIM_V1_CROSSING if args.graphsim_v1 else None,
    )


def run(args: argparse.Namespace) -> int:
    """Annotate; exit 1 when any input failed (the others are still written).

    SIGTERM stops the run like Ctrl-C (no partial output is left): exit 143, Ctrl-C 130.
    """
    if args.address is not None and args.engine != Engine.RAY.value:
        raise GraphsimInputError("--address needs --engine ray")
    options = AnnotateOptions(
        model_path=args.model,
        tracks_topic=args.tracks_topic or TOPIC_TRACKS,
        ros2=ros2_options(args),
        map_topic=args.map_topic,
        foxglove=args.foxglove,
        bad_frames=BadFramePolicy.SKIP if args.skip_bad_frames else BadFramePolicy.FAIL,
        intra_op_threads=args.threads,
    )
    with sigterm_raises():
        summary, failures = annotate_many(
            args.inputs,
            args.out,
            options,
            workers=args.workers,
            show_progress=not args.no_progress,
            engine=Engine(args.engine),
            resume=not args.overwrite,
            ray_address=args.address,
            cpus_per_task=args.cpus_per_task,
        )
    if args.json:
        report = summary.to_dict() | {"failures": [{"input": f.input, "error": f.error} for f in failures]}
        print(json.dumps(report, indent=2))
    else:
        print(format_summary(summary, failures))
    for f in failures:
        print(f"graphsim annotate: error: {f.error}", file=sys.stderr)
    return 1 if failures else 0
