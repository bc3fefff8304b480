"""Options of the ROS 2 input and output (no heavy imports: the annotate and stream CLIs build them)."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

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
