"""Options of the ROS 2 input and output (no heavy imports: the annotate and stream CLIs build them)."""

from __future__ import annotations

import argparse
import enum
from dataclasses import dataclass, field
from typing import Any

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.ros2.convert import EgoOptions
from graphsim.runtime.ros2.lanelet2 import MapOptions

TOPIC_AUTOWARE_TRACKS = "/perception/object_recognition/tracking/objects"
TOPIC_AUTOWARE_KINEMATIC_STATE = "/localization/kinematic_state"
TOPIC_TF = "/tf"
TOPIC_ROS2_CROSSING = "/graphsim/crossing"
TOPIC_GRAPHSIM_V1_CROSSING = "/graphsim/crossing_v1"


class EgoSource(enum.Enum):
    """Which message gives the live ego pose (a bag's ego channel says so by its type)."""

    ODOMETRY = "odometry"  # nav_msgs/msg/Odometry (Autoware's /localization/kinematic_state)
    TF = "tf"  # the <tracks frame> -> ego frame transforms of tf2_msgs/msg/TFMessage (/tf)

    @property
    def default_topic(self) -> str:
        return TOPIC_AUTOWARE_KINEMATIC_STATE if self is EgoSource.ODOMETRY else TOPIC_TF


@dataclass(frozen=True)
class Ros2Options:
    """Where the tracks, the ego and the map of a ROS 2 source are, and where predictions go.

    Attributes:
        map_file: The Lanelet2 ``.osm`` map (required: Autoware's ``/map/vector_map`` is a binary
            Lanelet2 serialisation only the C++ library reads).
        map: How to read it.
        tracks_topic: ``autoware_perception_msgs/msg/TrackedObjects`` topic.
        ego_topic: ``nav_msgs/msg/Odometry`` topic, or a ``tf2_msgs/msg/TFMessage`` topic
            (``/tf``) whose ``<tracks frame> → ego_frame`` transforms give the ego pose.
        ego_frame: The ego's TF frame (``child_frame_id``) when ``ego_topic`` carries TF.
        ego: Ego id, size and the largest pose age.
        predictions_topic: Output ``graphsim_msgs/msg/CrossingPredictions`` topic.
        graphsim_v1_topic: When set, predictions are also written there as ``graphsim.v1``
            protobuf (the file then mixes encodings: not a pure ``ros2`` profile file).
    """

    map_file: str
    map: MapOptions = field(default_factory=MapOptions)
    tracks_topic: str = TOPIC_AUTOWARE_TRACKS
    ego_topic: str = TOPIC_AUTOWARE_KINEMATIC_STATE
    ego_frame: str = "base_link"
    ego: EgoOptions = field(default_factory=EgoOptions)
    predictions_topic: str = TOPIC_ROS2_CROSSING
    graphsim_v1_topic: str | None = None

    def __post_init__(self) -> None:
        topics = [self.tracks_topic, self.ego_topic, self.predictions_topic]
        if self.graphsim_v1_topic is not None:
            topics.append(self.graphsim_v1_topic)
        for t in topics:
            if not t.startswith("/") or t.endswith("/") or "//" in t:
                raise GraphsimInputError(f"ROS 2 topic '{t}' must be absolute ('/a/b'), without a trailing '/'")
        if len(set(topics)) != len(topics):
            raise GraphsimInputError(f"ROS 2 topics must differ: {topics}")


def parse_origin(text: str | None) -> dict[str, float]:
    """``LAT,LON[,ALT]`` as :class:`MapOptions` fields (empty for ``None``)."""
    if text is None:
        return {}
    try:
        parts = [float(v) for v in text.split(",")]
    except ValueError as exc:
        raise GraphsimInputError(f"map origin '{text}' is not LAT,LON[,ALT]") from exc
    if len(parts) not in (2, 3):
        raise GraphsimInputError(f"map origin '{text}' is not LAT,LON[,ALT]")
    return {
        "origin_lat_deg": parts[0],
        "origin_lon_deg": parts[1],
        "origin_alt_m": parts[2] if len(parts) == 3 else 0.0,
    }


# --- command-line flags (one home: the stream, replay and annotate CLIs add them from here) ---------


def _add_ego_frame(group: Any) -> None:
    group.add_argument(
        "--ego-frame",
        default="base_link",
        metavar="FRAME",
        help="the ego's TF frame (child_frame_id of the <tracks frame> -> ego transforms) when the ego is TF",
    )


def add_rmw_zenoh_arguments(group: Any) -> None:
    """``--domain-id``, ``--ego-source``, ``--ego-topic``, ``--ego-frame`` of a live rmw_zenoh side
    (``graphsim-stream --ros2``, ``graphsim replay --ros2``): nothing says the ego's type but the flag."""
    group.add_argument("--domain-id", type=int, default=0, metavar="N", help="ROS_DOMAIN_ID (default 0)")
    group.add_argument(
        "--ego-source",
        choices=[s.value for s in EgoSource],
        default=EgoSource.ODOMETRY.value,
        help="the ego pose from nav_msgs/Odometry (default) or from the <tracks frame> -> --ego-frame transforms "
        "of tf2_msgs/TFMessage",
    )
    group.add_argument(
        "--ego-topic",
        default=None,
        metavar="TOPIC",
        help=f"the ego's topic (default {TOPIC_AUTOWARE_KINEMATIC_STATE}; {TOPIC_TF} with --ego-source tf)",
    )
    _add_ego_frame(group)


def rmw_zenoh_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The ``Ros2StreamOptions`` fields of :func:`add_rmw_zenoh_arguments`' flags."""
    source = EgoSource(args.ego_source)
    return {
        "domain_id": args.domain_id,
        "ego_source": source,
        "ego_topic": args.ego_topic or source.default_topic,
        "ego_frame": args.ego_frame,
    }


def add_bag_ego_arguments(group: Any) -> None:
    """``--ego-topic`` and ``--ego-frame`` of ROS 2 bags (``graphsim annotate``): the ego channel's
    type says whether it is Odometry or TF."""
    group.add_argument(
        "--ego-topic",
        default=TOPIC_AUTOWARE_KINEMATIC_STATE,
        help=f"nav_msgs/Odometry or tf2_msgs/TFMessage topic of the ego (default {TOPIC_AUTOWARE_KINEMATIC_STATE})",
    )
    _add_ego_frame(group)
