"""``graphsim-stream --ros2``: the adapter and the Lanelet2 map from the command line."""

from __future__ import annotations

import argparse

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.proto import pb
from graphsim.runtime.ros2.lanelet2 import MapOptions, read_lanelet2
from graphsim.runtime.ros2.options import TOPIC_AUTOWARE_TRACKS, parse_origin, rmw_zenoh_fields
from graphsim.runtime.ros2.rmw_zenoh import Ros2StreamAdapter, Ros2StreamOptions


def ros2_adapter_and_map(args: argparse.Namespace) -> tuple[Ros2StreamAdapter, pb.LaneMap]:
    """The stream adapter and lane map of ``--ros2`` flags.

    Raises:
        GraphsimInputError: No ``--map`` (rmw_zenoh carries no map graphsim reads), or bad options.
    """
    if args.map is None:
        raise GraphsimInputError("--ros2 needs the Lanelet2 map: --map MAP.osm")
    options = Ros2StreamOptions(
        tracks_topic=args.ros2_tracks_topic or TOPIC_AUTOWARE_TRACKS,
        exact_type_hash=args.exact_type_hash,
        **rmw_zenoh_fields(args),
    )
    return Ros2StreamAdapter(options), read_lanelet2(args.map, MapOptions(**parse_origin(args.map_origin)))
