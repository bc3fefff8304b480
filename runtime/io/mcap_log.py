"""Streaming reader and writer for graphsim mcap logs (see ``docs/format.md``).

Messages are protobuf-encoded with their schemas embedded as ``FileDescriptorSet`` records,
so any mcap reader (Foxglove, ``mcap-protobuf-support``) decodes them without graphsim.
Memory is bounded by one chunk on both sides, whatever the log length. Writers write to a
``.partial`` sibling and rename on success, so a failed run never leaves a log that looks
complete.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import Descriptor, FileDescriptor
from google.protobuf.message import DecodeError, Message
from mcap.reader import make_reader
from mcap.records import Channel, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.proto import pb

TOPIC_TRACKS = "/graphsim/tracks"
TOPIC_MAP = "/graphsim/map"
TOPIC_LABELS = "/graphsim/labels"
TOPIC_CROSSING = "/graphsim/crossing"
PROFILE = "graphsim"
# Schema names of the graphsim.v1 messages, as written by LogWriter and matched by readers.
TRACKS_SCHEMA = "graphsim.v1.TrackedObjects"
MAP_SCHEMA = "graphsim.v1.LaneMap"

MESSAGE_TYPES: dict[str, type[Message]] = {
    "graphsim.v1.TrackedObjects": pb.TrackedObjects,
    "graphsim.v1.LaneMap": pb.LaneMap,
    "graphsim.v1.CrossingLabels": pb.CrossingLabels,
    "graphsim.v1.CrossingPredictions": pb.CrossingPredictions,
}


def file_descriptor_set(descriptor: Descriptor) -> bytes:
    """Serialised ``FileDescriptorSet`` of a message type and all the files it imports."""
    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: FileDescriptor) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        proto = fds.file.add()
        fd.CopyToProto(proto)

    add(descriptor.file)
    return fds.SerializeToString()


def partial_path(path: Path) -> Path:
    """The temporary name a writer uses until the output is complete."""
    return path.with_name(path.name + ".partial")


class LogWriter:
    """Write protobuf messages to an mcap log, one channel per topic.

    Use as a context manager: on a clean exit the log is finished and renamed into place;
    on an exception the partial file is removed.

    Args:
        path: Output ``.mcap`` path.
        chunk_size: mcap chunk size in bytes (memory bound while writing).
        compression: ``"zstd"``, ``"lz4"`` or ``"none"``.
        metadata: Optional ``graphsim`` metadata record (string → string).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_size: int = 1 << 20,
        compression: str = "zstd",
        metadata: dict[str, str] | None = None,
    ) -> None:
        self.path = Path(path)
        self._tmp = partial_path(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self._closed = False
        try:
            self._file: IO[bytes] = open(self._tmp, "wb")  # noqa: SIM115 - closed in close()/abort()
            self._writer = Writer(
                self._file,
                chunk_size=chunk_size,
                compression={
                    "zstd": CompressionType.ZSTD,
                    "lz4": CompressionType.LZ4,
                    "none": CompressionType.NONE,
                }[compression],
            )
            self._writer.start(profile=PROFILE)
            if metadata:
                self._writer.add_metadata("graphsim", dict(metadata))
        except BaseException:
            # Before __init__ returns there is no writer for a caller to abort, and a stop (Ctrl-C,
            # SIGTERM) can land here: the partial file exists from the open on.
            self._tmp.unlink(missing_ok=True)
            raise

    @property
    def writer(self) -> Writer:
        """The underlying mcap writer, for records this class does not wrap."""
        return self._writer

    def schema_id(self, descriptor: Descriptor) -> int:
        """Register (once) and return the schema id of a protobuf message type."""
        name = descriptor.full_name
        if name not in self._schemas:
            self._schemas[name] = self._writer.register_schema(
                name=name, encoding="protobuf", data=file_descriptor_set(descriptor)
            )
        return self._schemas[name]

    def channel_id(self, topic: str, descriptor: Descriptor) -> int:
        """Register (once) and return the channel id of a topic carrying ``descriptor``."""
        if topic not in self._channels:
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="protobuf", schema_id=self.schema_id(descriptor)
            )
        return self._channels[topic]

    def write(self, topic: str, message: Message, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Write one protobuf message on ``topic``."""
        channel = self.channel_id(topic, message.DESCRIPTOR)
        seq = self._sequence.get(channel, 0)
        self._sequence[channel] = seq + 1
        self._writer.add_message(
            channel_id=channel,
            log_time=int(log_time_ns),
            data=message.SerializeToString(deterministic=True),
            publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
            sequence=seq,
        )

    def write_tracks(self, msg: pb.TrackedObjects) -> None:
        """Write a tracks frame stamped with its own ``timestamp_ns``."""
        self.write(TOPIC_TRACKS, msg, msg.timestamp_ns)

    def write_map(self, lane_map: pb.LaneMap, log_time_ns: int) -> None:
        """Write the lane map (once, at the start of the log)."""
        self.write(TOPIC_MAP, lane_map, log_time_ns)

    def write_labels(self, labels: pb.CrossingLabels, log_time_ns: int) -> None:
        """Write the ground-truth labels (once)."""
        self.write(TOPIC_LABELS, labels, log_time_ns)

    def write_predictions(self, msg: pb.CrossingPredictions) -> None:
        """Write predictions stamped with the tracks frame they answer."""
        self.write(TOPIC_CROSSING, msg, msg.timestamp_ns)

    def close(self) -> None:
        """Finish the log and rename it into place."""
        if self._closed:
            return
        self._writer.finish()
        self._file.close()
        os.replace(self._tmp, self.path)
        self._closed = True

    def abort(self) -> None:
        """Discard the partial output."""
        if self._closed:
            return
        self._file.close()
        self._tmp.unlink(missing_ok=True)
        self._closed = True

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


@dataclass(frozen=True)
class LogMessage:
    """One decoded message of a graphsim log."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    message: Any


def _decode(schema_name: str, data: bytes, where: str) -> Message:
    cls = MESSAGE_TYPES.get(schema_name)
    if cls is None:
        raise GraphsimInputError(f"{where}: unknown schema '{schema_name}'")
    msg = cls()
    try:
        msg.ParseFromString(data)
    except DecodeError as exc:
        raise GraphsimInputError(f"{where}: cannot decode {schema_name}: {exc}") from exc
    return msg


def iter_mcap(path: Path, topics: Iterable[str] | None, what: str = "") -> Iterator[tuple[int, Any, Any, Any]]:
    """``(index, schema, channel, message)`` of every mcap message on ``topics``, in log-time order
    (``index`` counts from 1). The one place a log is opened for :func:`iter_log`, :func:`iter_raw` and
    a ROS 2 bag's replay.

    Raises:
        GraphsimInputError: The file is unreadable, corrupt or truncated (``what`` ends the message).
    """
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise GraphsimInputError(f"{path}: cannot open ({exc.strerror})") from exc
    index = 0
    try:
        for schema, channel, message in make_reader(f).iter_messages(topics=topics):
            index += 1
            yield index, schema, channel, message
    except Exception as exc:  # the mcap reader, zstd, lz4 and struct raise many types on bad bytes
        if isinstance(exc, GraphsimInputError):
            raise
        raise GraphsimInputError(
            f"{path}: corrupt or truncated mcap after {index} messages{what}: {type(exc).__name__}: {exc}"
        ) from exc
    finally:
        f.close()


def iter_log(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[LogMessage]:
    """Stream the graphsim messages of a log in log-time order.

    Channels with schemas graphsim does not know are skipped. Works on logs without a
    summary section (e.g. truncated recordings) by reading them sequentially.

    Raises:
        GraphsimInputError: The file is unreadable, corrupt or truncated, or a message does
            not decode; the message names the file and the record.
    """
    path = Path(path)
    wanted = None if topics is None else set(topics)
    for index, schema, channel, message in iter_mcap(path, wanted):
        if schema is None or schema.name not in MESSAGE_TYPES:
            continue
        where = f"{path}: message {index} on '{channel.topic}' at log time {message.log_time}"
        yield LogMessage(
            topic=channel.topic,
            log_time_ns=message.log_time,
            publish_time_ns=message.publish_time,
            message=_decode(schema.name, message.data, where),
        )


def iter_raw(path: str | Path, topic: str, schema_name: str) -> Iterator[tuple[int, bytes]]:
    """``(log_time_ns, raw bytes)`` of every message on ``topic``, in log-time order, undecoded.

    Raises:
        GraphsimInputError: The log is unreadable, corrupt or truncated, or the channel carries
            another schema than ``schema_name`` (e.g. :data:`TRACKS_SCHEMA`).
    """
    for _, schema, channel, message in iter_mcap(Path(path), [topic], f" on '{topic}'"):
        if schema is None or schema.name != schema_name:
            raise GraphsimInputError(
                f"{path}: channel '{channel.topic}' carries schema "
                f"'{None if schema is None else schema.name}', expected '{schema_name}'"
            )
        yield message.log_time, bytes(message.data)


def iter_tracks(path: str | Path, topic: str = TOPIC_TRACKS) -> Iterator[pb.TrackedObjects]:
    """Stream the ``TrackedObjects`` frames of a log."""
    for item in iter_log(path, topics=[topic]):
        if isinstance(item.message, pb.TrackedObjects):
            yield item.message


def _first(path: str | Path, topic: str, cls: type[Message]) -> Any:
    for item in iter_log(path, topics=[topic]):
        if isinstance(item.message, cls):
            return item.message
    return None


def read_labels(path: str | Path, topic: str = TOPIC_LABELS) -> pb.CrossingLabels | None:
    """The first ``CrossingLabels`` of a log, or ``None`` if it has none."""
    return _first(path, topic, pb.CrossingLabels)


MCAP_MAGIC = b"\x89MCAP0\r\n"


def load_map(path: str | Path) -> pb.LaneMap:
    """Read a lane map from a serialised ``LaneMap`` protobuf file or an mcap log holding one.

    Raises:
        GraphsimInputError: The file is unreadable, does not decode, or holds no map / no lanes.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise GraphsimInputError(f"{path}: cannot open map ({exc.strerror})") from exc
    if head == MCAP_MAGIC:
        lane_map = read_map(path)
        if lane_map is None:
            raise GraphsimInputError(f"{path}: the log has no '{TOPIC_MAP}' LaneMap message")
    else:
        lane_map = pb.LaneMap()
        try:
            lane_map.ParseFromString(path.read_bytes())
        except DecodeError as exc:
            raise GraphsimInputError(f"{path}: neither an mcap log nor a LaneMap protobuf: {exc}") from exc
    if not lane_map.lanes:
        raise GraphsimInputError(f"{path}: the lane map has no lanes (field 'lanes')")
    return lane_map


def iter_records(f: IO[bytes], path: Path) -> Iterator[Any]:
    """Raw mcap records of a file in order, any reader failure as a :class:`GraphsimInputError`."""
    reader = StreamReader(f, validate_crcs=True)
    records = reader.records
    index = 0
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except Exception as exc:  # the mcap reader, zstd and struct raise many types on bad bytes
            raise GraphsimInputError(
                f"{path}: corrupt or truncated mcap at byte {f.tell()} after {index} records: "
                f"{type(exc).__name__}: {exc}"
            ) from exc
        index += 1
        yield record


def read_map(path: str | Path, map_topic: str = TOPIC_MAP) -> pb.LaneMap | None:
    """The first ``LaneMap`` on ``map_topic`` in file order, or ``None`` if the log has none.

    Read as a stream of raw records that stops at the map, so a log truncated after its map
    still gives it. (:func:`load_map` also takes a bare ``LaneMap`` protobuf file.)

    Raises:
        GraphsimInputError: The log is unreadable or corrupt before the map, or the map does not decode.
    """
    path = Path(path)
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed by the with below
    except OSError as exc:
        raise GraphsimInputError(f"{path}: cannot open ({exc.strerror})") from exc
    with f:
        schemas: dict[int, str] = {}
        map_channels: set[int] = set()
        for record in iter_records(f, path):
            if isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                if record.topic == map_topic and schemas.get(record.schema_id) == MAP_SCHEMA:
                    map_channels.add(record.id)
            elif isinstance(record, McapMessage) and record.channel_id in map_channels:
                lane_map = pb.LaneMap()
                try:
                    lane_map.ParseFromString(record.data)
                except DecodeError as exc:
                    raise GraphsimInputError(f"{path}: LaneMap on '{map_topic}' does not decode: {exc}") from exc
                return lane_map
    return None
