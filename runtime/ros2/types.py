"""The ROS 2 message types graphsim reads and writes, from the ``.msg`` files shipped in ``msg/``.

``msg/<package>/msg/<Type>.msg`` holds the public definitions of the messages graphsim reads
(``autoware_perception_msgs/msg/TrackedObjects``, ``nav_msgs/msg/Odometry``,
``tf2_msgs/msg/TFMessage`` and what they contain) and the two it defines itself
(``graphsim_msgs/msg/CrossingPredictions``, ``graphsim_msgs/msg/PedestrianCrossing``). They are
registered in a ``rosbags`` typestore, which encodes and decodes CDR, writes the concatenated
definition an mcap ``ros2msg`` schema embeds, and computes the REP-2011 ``RIHS01`` type hash that
rmw_zenoh puts in its key expressions.
"""

from __future__ import annotations

import functools
import importlib.resources
from typing import Any

from graphsim.runtime.common.errors import require_extra

TRACKED_OBJECTS = "autoware_perception_msgs/msg/TrackedObjects"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
CROSSING_PREDICTIONS = "graphsim_msgs/msg/CrossingPredictions"
PEDESTRIAN_CROSSING = "graphsim_msgs/msg/PedestrianCrossing"

EXTRA = "ros2"


def msg_files() -> dict[str, str]:
    """``{"pkg/msg/Type": definition text}`` of every shipped ``.msg`` file."""
    root = importlib.resources.files("graphsim.runtime.ros2").joinpath("msg")
    out: dict[str, str] = {}
    for package in sorted(root.iterdir(), key=lambda p: p.name):
        folder = package.joinpath("msg")
        if not folder.is_dir():
            continue
        for path in sorted(folder.iterdir(), key=lambda p: p.name):
            if path.name.endswith(".msg"):
                out[f"{package.name}/msg/{path.name[:-4]}"] = path.read_text(encoding="utf-8")
    return out


@functools.cache
def typestore() -> Any:
    """A ``rosbags`` typestore holding exactly the shipped definitions (built once per process).

    Raises:
        MissingExtraError: ``rosbags`` is not installed (the ``ros2`` extra).
    """
    require_extra("rosbags", EXTRA)
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    types: dict[str, Any] = {}
    for name, text in msg_files().items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def msgdef(typename: str) -> str:
    """The ``ros2msg`` schema text of a type: its definition, then each dependency after a ``MSG:`` line."""
    text, _ = typestore().generate_msgdef(typename, ros_version=2)
    return text


def type_hash(typename: str) -> str:
    """The REP-2011 type hash, ``RIHS01_<64 hex digits>``."""
    return typestore().hash_rihs01(typename)


def dds_type_name(typename: str) -> str:
    """The DDS name of a ROS 2 type, as in rmw key expressions: ``pkg::msg::dds_::Type_``."""
    package, kind, name = typename.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def message_class(typename: str) -> Any:
    """The typestore's dataclass of ``typename``."""
    return typestore().types[typename]


def serialize(message: Any, typename: str) -> bytes:
    """CDR bytes (little-endian, with the 4-byte encapsulation header) of a typestore message."""
    return bytes(typestore().serialize_cdr(message, typename))


def deserialize(data: bytes | memoryview, typename: str) -> Any:
    """A typestore message from CDR bytes with their encapsulation header."""
    return typestore().deserialize_cdr(data, typename)
