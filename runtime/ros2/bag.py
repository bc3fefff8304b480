"""ROS 2 bags (mcap, profile ``ros2``) in ``graphsim annotate``: the tracks codec and a bag writer.

:class:`Ros2TracksCodec` is what :mod:`graphsim.runtime.apps.annotate` asks, record by record, when
the input's profile is ``ros2``: which channel holds the tracks and which the ego, what graphsim
frame a tracks message is, and how predictions are written (``graphsim_msgs/msg/CrossingPredictions``
in CDR, its definition embedded as a ``ros2msg`` schema; optionally ``graphsim.v1`` protobuf too).

A bag's embedded definition of ``TrackedObjects`` / ``Odometry`` is compared with the shipped one
by type hash: equal, the fast decoders of :mod:`graphsim.runtime.ros2.cdr` run; different (another
Autoware release), the bag's own definition is registered in a private typestore and decoded
generically, reading the fields graphsim needs by name.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.mcap_log import file_descriptor_set, partial_path
from graphsim.runtime.proto import pb
from graphsim.runtime.ros2 import cdr, convert, types
from graphsim.runtime.ros2.cdr_rows import arrays_of_rows
from graphsim.runtime.ros2.ego import EgoBuffer
from graphsim.runtime.ros2.lanelet2 import read_lanelet2
from graphsim.runtime.ros2.options import Ros2Options

PROFILE = "ros2"
_SEPARATOR = re.compile(r"^={10,}\s*$", re.MULTILINE)


def parse_msgdef(name: str, text: str) -> dict[str, Any]:
    """The typestore types of an embedded ``ros2msg`` schema (a definition, then ``MSG: pkg/Type`` sections).

    Raises:
        GraphsimInputError: A section does not parse.
    """
    from rosbags.typesys import get_types_from_msg

    out: dict[str, Any] = {}
    sections = _SEPARATOR.split(text)
    for k, section in enumerate(sections):
        typename = name
        if k:
            head, _, section = section.strip("\n").partition("\n")
            if not head.startswith("MSG:"):
                raise GraphsimInputError(f"schema '{name}': section {k} does not start with 'MSG: <type>'")
            typename = head[4:].strip()
            if typename.count("/") == 1:
                typename = typename.replace("/", "/msg/")
        try:
            out.update(get_types_from_msg(section, typename))
        except Exception as exc:  # rosbags raises its own parse errors
            raise GraphsimInputError(f"schema '{name}': definition of '{typename}' does not parse: {exc}") from exc
    return out


class _Decoder:
    """Decodes one input type: fast when the bag's definition hashes as the shipped one."""

    def __init__(self, typename: str, schema_data: bytes, where: str) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.typename = typename
        self.store = None
        try:
            text = schema_data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise GraphsimInputError(f"{where}: schema '{typename}' is not UTF-8 text") from exc
        store = get_typestore(Stores.EMPTY)
        try:
            store.register(parse_msgdef(typename, text))
            embedded_hash = store.hash_rihs01(typename)
        except GraphsimInputError:
            raise
        except Exception as exc:  # a definition that refers to a type it does not include
            raise GraphsimInputError(f"{where}: schema '{typename}' is incomplete: {exc}") from exc
        if embedded_hash != types.type_hash(typename):
            self.store = store

    @property
    def fast(self) -> bool:
        """Whether the shipped layout decodes it."""
        return self.store is None

    def generic(self, data: bytes, what: str) -> Any:
        try:
            return self.store.deserialize_cdr(data, self.typename)
        except Exception as exc:  # struct / index / assertion errors of the generated decoder
            raise GraphsimInputError(f"{what}: CDR does not decode as the bag's {self.typename}: {exc}") from exc


@dataclass
class _Channel:
    topic: str
    role: str  # "tracks" | "ego"
    decoder: _Decoder


class Ros2TracksCodec:
    """Reads Autoware tracks and the ego from a ROS 2 bag's records; writes predictions.

    Args:
        path: The bag (for messages).
        options: Topics, map and ego options.
        foxglove_topics: Topics the Foxglove channels will use (reserved like the prediction ones).

    Raises:
        GraphsimInputError: The map does not read (see :func:`read_lanelet2`).
    """

    def __init__(self, path: Path, options: Ros2Options, foxglove_topics: Iterable[str] = ()) -> None:
        types.typestore()  # the extra is there, before any record is copied
        self.path = path
        self.options = options
        self.lane_map = read_lanelet2(options.map_file, options.map)
        self.reserved = {options.predictions_topic, *foxglove_topics}
        if options.graphsim_v1_topic is not None:
            self.reserved.add(options.graphsim_v1_topic)
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, _Channel] = {}
        self.ego = EgoBuffer()
        self.frame_id = "map"
        self._out: dict[str, int] = {}
        self._sequence: dict[int, int] = {}

    @property
    def tracks_topic(self) -> str:
        return self.options.tracks_topic

    def on_schema(self, schema_id: int, name: str, encoding: str, data: bytes) -> None:
        self.schemas[schema_id] = (name, encoding, data)

    def on_channel(self, channel_id: int, topic: str, message_encoding: str, schema_id: int) -> bool:
        """Note a channel; ``True`` when it is the tracks channel.

        Raises:
            GraphsimInputError: The channel uses an output topic, or the tracks / ego channel has
                another type or encoding than graphsim reads.
        """
        if topic in self.reserved:
            raise GraphsimInputError(f"{self.path}: already has a channel '{topic}'; annotate the original bag")
        if topic not in (self.options.tracks_topic, self.options.ego_topic):
            return False
        name, encoding, data = self.schemas.get(schema_id, ("", "", b""))
        where = f"{self.path}: channel '{topic}'"
        wanted = [types.TRACKED_OBJECTS] if topic == self.options.tracks_topic else [types.ODOMETRY, types.TF_MESSAGE]
        if name not in wanted or encoding != "ros2msg" or message_encoding != "cdr":
            raise GraphsimInputError(
                f"{where} has type '{name or '?'}' (schema encoding '{encoding}', message encoding "
                f"'{message_encoding}'); graphsim reads {' or '.join(wanted)} in cdr with a ros2msg schema"
            )
        role = "tracks" if topic == self.options.tracks_topic else "ego"
        self.channels[channel_id] = _Channel(topic, role, _Decoder(name, data, where))
        return role == "tracks"

    def observe(self, channel_id: int, data: bytes, what: str) -> None:
        """An ego message: add its pose (a malformed one names the record and is an input error)."""
        ch = self.channels.get(channel_id)
        if ch is None or ch.role != "ego":
            return
        if ch.decoder.typename == types.ODOMETRY:
            pose = (
                cdr.decode_odometry(data, what)
                if ch.decoder.fast
                else convert.pose_of_odometry_message(ch.decoder.generic(data, what))
            )
            self.ego.add(pose)
        else:
            store = ch.decoder.store or types.typestore()
            try:
                message = store.deserialize_cdr(data, types.TF_MESSAGE)
            except Exception as exc:
                raise GraphsimInputError(f"{what}: CDR does not decode as {types.TF_MESSAGE}: {exc}") from exc
            for pose in convert.poses_of_tf_message(message, self.frame_id, self.options.ego_frame):
                self.ego.add(pose)

    def decode(self, channel_id: int, data: bytes, what: str) -> pb.TrackedObjects:
        """The graphsim frame of a tracks message.

        Raises:
            GraphsimInputError: Undecodable CDR, or no ego pose near the frame's stamp.
        """
        ch = self.channels[channel_id]
        if ch.decoder.fast:
            tracked = cdr.decode_tracked_arrays(data, what)
        else:
            try:
                tracked = arrays_of_rows(*convert.rows_of_message(ch.decoder.generic(data, what)))
            except AttributeError as exc:
                raise GraphsimInputError(f"{what}: the bag's {types.TRACKED_OBJECTS} lacks a field: {exc}") from exc
        self.frame_id = tracked.frame_id or self.frame_id
        ego = self.ego.at(tracked.stamp_ns, round(2e9 * self.options.ego.max_age_s))
        if ego is None:
            raise GraphsimInputError(f"{what}: no ego pose on '{self.options.ego_topic}' before this tracks frame")
        return convert.to_proto(tracked, ego, self.options.ego, what)

    def write_predictions(
        self, writer: Any, predictions: pb.CrossingPredictions, log_time: int, publish_time: int
    ) -> None:
        """Write the ROS 2 (and, when asked, the graphsim.v1) predictions message."""
        data = types.serialize(convert.predictions_message(predictions, self.frame_id), types.CROSSING_PREDICTIONS)
        self._add(writer, self.options.predictions_topic, "ros2", data, log_time, publish_time)
        if self.options.graphsim_v1_topic is not None:
            self._add(
                writer,
                self.options.graphsim_v1_topic,
                "protobuf",
                predictions.SerializeToString(deterministic=True),
                log_time,
                publish_time,
            )

    def _add(self, writer: Any, topic: str, kind: str, data: bytes, log_time: int, publish_time: int) -> None:
        if topic not in self._out:
            if kind == "ros2":
                schema = writer.register_schema(
                    types.CROSSING_PREDICTIONS, "ros2msg", types.msgdef(types.CROSSING_PREDICTIONS).encode()
                )
                self._out[topic] = writer.register_channel(topic=topic, message_encoding="cdr", schema_id=schema)
            else:
                d = pb.CrossingPredictions.DESCRIPTOR
                schema = writer.register_schema(d.full_name, "protobuf", file_descriptor_set(d))
                self._out[topic] = writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=schema)
        channel = self._out[topic]
        seq = self._sequence.get(channel, 0)
        self._sequence[channel] = seq + 1
        writer.add_message(channel_id=channel, log_time=log_time, data=data, publish_time=publish_time, sequence=seq)


def write_autoware_bag(
    frames: Iterable[pb.TrackedObjects],
    path: str | Path,
    tracks_topic: str = "/perception/object_recognition/tracking/objects",
    odometry_topic: str = "/localization/kinematic_state",
) -> Path:
    """Write graphsim frames as a ROS 2 bag: ``TrackedObjects`` and the ego as ``Odometry``, both
    stamped (header and log time) with the frame's ``timestamp_ns``, the odometry first.

    For examples, tests and replaying graphsim logs into ROS 2 tools. Written with the mcap ROS 2
    profile; the schemas are the shipped definitions. Written to ``<path>.partial`` and renamed
    when complete.
    """
    import os

    from mcap.writer import CompressionType, Writer

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = partial_path(path)
    try:
        with open(tmp, "wb") as f:
            w = Writer(f, compression=CompressionType.ZSTD)
            w.start(profile=PROFILE, library="graphsim")
            channels = {}
            for topic, typename in ((odometry_topic, types.ODOMETRY), (tracks_topic, types.TRACKED_OBJECTS)):
                schema = w.register_schema(typename, "ros2msg", types.msgdef(typename).encode())
                channels[typename] = w.register_channel(topic=topic, message_encoding="cdr", schema_id=schema)
            for seq, frame in enumerate(frames):
                t = int(frame.timestamp_ns)
                odom = types.serialize(convert.odometry_message(frame), types.ODOMETRY)
                w.add_message(channels[types.ODOMETRY], log_time=t, data=odom, publish_time=t, sequence=seq)
                tracks = types.serialize(convert.tracked_objects_message(frame), types.TRACKED_OBJECTS)
                w.add_message(channels[types.TRACKED_OBJECTS], log_time=t, data=tracks, publish_time=t, sequence=seq)
            w.finish()
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
