"""``graphsim replay LOG.mcap --vehicle V``: a thin wrapper over :func:`graphsim.runtime.apps.replay.replay`."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from graphsim.runtime.apps.zenoh_args import add_zenoh_arguments, zenoh_overrides
from graphsim.runtime.common.configio import from_dict, to_dict
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.mcap_log import TOPIC_MAP, TOPIC_TRACKS
from graphsim.runtime.io.zenoh_keys import ZenohSettings
from graphsim.runtime.ros2.options import add_rmw_zenoh_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``graphsim replay``."""
    parser.add_argument("log", type=Path, metavar="LOG.mcap", help="log to publish")
    parser.add_argument("--vehicle", help="vehicle id: keys <prefix>/<vehicle>/{map,tracks} (not with --ros2)")
    parser.add_argument("--speed", type=float, default=1.0, help="playback rate relative to the recording")
    parser.add_argument("--tracks-topic", default=TOPIC_TRACKS, help=f"the log's tracks channel ({TOPIC_TRACKS})")
    parser.add_argument("--map-topic", default=TOPIC_MAP, help=f"the log's map channel ({TOPIC_MAP})")
    parser.add_argument(
        "--wait-subscriber-s", type=float, default=10.0, metavar="S", help="wait this long for a subscriber"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_zenoh_arguments(parser)
    ros2 = parser.add_argument_group("ROS 2 bags over rmw_zenoh (docs/ros2.md)")
    ros2.add_argument(
        "--ros2",
        action="store_true",
        help="LOG is a ROS 2 bag: publish its Autoware tracks and ego (Odometry or /tf) on their rmw_zenoh keys",
    )
    add_rmw_zenoh_arguments(ros2)


def run(args: argparse.Namespace) -> int:
    """Replay the log; prints a JSON summary; 1 if no frame was published."""
    from tqdm import tqdm

    from graphsim.runtime.apps.replay import ReplayConfig, count_messages, replay

    logging.basicConfig(level=logging.INFO, format="%(asctime)s graphsim replay %(levelname)s %(message)s")
    if args.ros2:
        return _run_ros2(args)
    if args.vehicle is None:
        raise GraphsimInputError("--vehicle is required (unless --ros2)")
    config = ReplayConfig(
        vehicle=args.vehicle,
        prefix=args.prefix or "graphsim",
        speed=args.speed,
        zenoh=from_dict(ZenohSettings, zenoh_overrides(args, to_dict(ZenohSettings()))),
        tracks_topic=args.tracks_topic,
        map_topic=args.map_topic,
        wait_subscriber_s=args.wait_subscriber_s,
    )
    total = count_messages(args.log, config.tracks_topic)
    with tqdm(total=total, unit="frame", desc=f"replay {args.vehicle}", disable=args.no_progress) as bar:
        summary = replay(args.log, config, on_frame=lambda _n: bar.update(1))
    print(json.dumps(to_dict(summary)))
    if summary.frames == 0:
        print(f"graphsim replay: error: {args.log}: no message on '{config.tracks_topic}'", file=sys.stderr)
        return 1
    return 0


def _run_ros2(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from graphsim.runtime.apps.replay import count_messages
    from graphsim.runtime.ros2.options import TOPIC_AUTOWARE_TRACKS, rmw_zenoh_fields
    from graphsim.runtime.ros2.rmw_zenoh import Ros2StreamOptions, replay_ros2

    tracks_topic = TOPIC_AUTOWARE_TRACKS if args.tracks_topic == TOPIC_TRACKS else args.tracks_topic
    options = Ros2StreamOptions(tracks_topic=tracks_topic, **rmw_zenoh_fields(args))
    settings = from_dict(ZenohSettings, zenoh_overrides(args, to_dict(ZenohSettings())))
    total = count_messages(args.log, tracks_topic)
    with tqdm(total=total, unit="frame", desc=f"replay domain {args.domain_id}", disable=args.no_progress) as bar:
        summary = replay_ros2(
            args.log, settings, options, args.speed, args.wait_subscriber_s, on_frame=lambda _n: bar.update(1)
        )
    print(json.dumps(to_dict(summary)))
    if summary.frames == 0:
        print(f"graphsim replay: error: {args.log}: no message on '{tracks_topic}'", file=sys.stderr)
        return 1
    return 0
