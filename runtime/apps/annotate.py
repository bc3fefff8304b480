"""Annotate mcap logs with crossing predictions (``graphsim annotate``).

Each input is read as a stream of raw mcap records (memory bounded by one chunk whatever the
log length) and copied to a new log: every schema, channel, message (same bytes, log time,
publish time and sequence), attachment and metadata record, in input order. After each tracks
message the log gains one ``CrossingPredictions`` on ``/graphsim/crossing`` (and with
``foxglove`` a ``foxglove.SceneUpdate`` on ``/graphsim/scene``, after the map drawn once on
``/graphsim/scene_map``), stamped with the tracks
message's log and publish times so players show them together.

The output is written to ``<out>.partial`` and renamed only when the whole input was read and
the log finished, so a truncated or corrupt input never leaves an output that looks complete.
Its last data record says what it was made from (:mod:`graphsim.runtime.apps.provenance`), so a rerun
skips the logs whose output is finished and current and redoes the rest (:func:`run_log`).
Several inputs run in a spawn-safe process pool whose workers die with their parent, or on Ray
(:mod:`graphsim.runtime.apps.fleet`); one failing input does not stop the others.
"""

from __future__ import annotations

import concurrent.futures
import enum
import functools
import multiprocessing
import os
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO, Any

from google.protobuf.message import DecodeError
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from graphsim.runtime.apps.provenance import RECORD_NAME, HashingReader, make_provenance, stale_reason
from graphsim.runtime.common.configio import to_dict
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.common.shutdown import die_with_parent, stop_processes, worker_task
from graphsim.runtime.common.timing import TimingStats
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.inference.state import FrameRejectedError, StateConfig, VehicleState
from graphsim.runtime.io.foxglove_scene import TOPIC_SCENE, TOPIC_SCENE_MAP, map_scene, pedestrian_scene
from graphsim.runtime.io.mcap_log import TOPIC_CROSSING, TOPIC_MAP, TOPIC_TRACKS, file_descriptor_set, partial_path
from graphsim.runtime.lanes.degenerate import drop_degenerate
from graphsim.runtime.proto import pb
from graphsim.runtime.ros2.options import Ros2Options

TRACKS_SCHEMA = "graphsim.v1.TrackedObjects"
MAP_SCHEMA = "graphsim.v1.LaneMap"


class BadFramePolicy(enum.Enum):
    """What a tracks frame the predictor refuses (malformed, duplicate, ...) does to a log."""

    FAIL = "fail"  # the input fails with an error naming the message (default: no silent gaps)
    SKIP = "skip"  # the frame gets no prediction and is counted by reason in the summary


class Engine(enum.Enum):
    """Where several logs run."""

    PROCESSES = "processes"  # this process, or a process pool on this machine
    RAY = "ray"  # one Ray task per log, on a local Ray or a cluster (graphsim[fleet])


class LogStatus(enum.Enum):
    """What a run did with one log."""

    DONE = "done"  # annotated, the output written
    SKIPPED = "skipped"  # the output was already finished and current
    FAILED = "failed"  # no output written; the error names the file


@dataclass(frozen=True)
class AnnotateOptions:
    """How to annotate a log.

    Attributes:
        model_path: ONNX model; ``None`` for the shipped default.
        tracks_topic: Channel holding ``graphsim.v1.TrackedObjects``.
        map_topic: Channel holding the ``graphsim.v1.LaneMap``.
        foxglove: Also write a ``foxglove.SceneUpdate`` channel drawing the predictions.
        bad_frames: :class:`BadFramePolicy`.
        intra_op_threads: onnxruntime threads per process.
        state: The predictor's history bounds.
        chunk_size: Output mcap chunk size, bytes.
        ros2: How to read ROS 2 bags (profile ``ros2``: Autoware tracks, a Lanelet2 map); a ROS 2
            bag needs it, a graphsim log refuses it (``tracks_topic`` / ``map_topic`` apply to those).
    """

    model_path: str | None = None
    tracks_topic: str = TOPIC_TRACKS
    map_topic: str = TOPIC_MAP
    foxglove: bool = False
    bad_frames: BadFramePolicy = BadFramePolicy.FAIL
    intra_op_threads: int = 1
    state: StateConfig = field(default_factory=StateConfig)
    chunk_size: int = 1 << 20
    ros2: Ros2Options | None = None

    def __post_init__(self) -> None:
        if self.chunk_size < 1024:
            raise GraphsimInputError(f"chunk_size must be >= 1024, got {self.chunk_size}")

    def output_settings(self) -> dict[str, Any]:
        """The options that change the output bytes (the model is recorded by its hash; onnxruntime
        threads are left out, a rerun with another thread count reuses current outputs)."""
        return {
            "tracks_topic": self.tracks_topic,
            "map_topic": self.map_topic,
            "foxglove": self.foxglove,
            "bad_frames": self.bad_frames.value,
            "state": to_dict(self.state),
            "chunk_size": self.chunk_size,
            "ros2": None if self.ros2 is None else to_dict(self.ros2),
        }


@dataclass(frozen=True)
class LogOutcome:
    """One log of a run.

    Attributes:
        input: The input log.
        output: Its output path.
        status: :class:`LogStatus`.
        detail: Failed: the error (naming the file). Done: why it was (re)made. Skipped: empty.
    """

    input: str
    output: str
    status: LogStatus
    detail: str = ""

    def __post_init__(self) -> None:
        if self.status is LogStatus.FAILED and not self.detail:
            raise ValueError(f"{self.input}: a failed log needs its error")

    def to_dict(self) -> dict[str, str]:
        """JSON-ready record."""
        out = {"input": self.input, "output": self.output, "status": self.status.value}
        if self.status is LogStatus.FAILED:
            out["error"] = self.detail
        elif self.detail:
            out["reason"] = self.detail
        return out


@dataclass
class AnnotateSummary:
    """What annotating one or several logs did.

    Attributes:
        inputs: Input logs.
        outputs: Written logs (complete ones only).
        frames: Tracks frames answered with a prediction message.
        pedestrians: Distinct pedestrian track ids, summed over logs.
        predictions: Pedestrian predictions written.
        positives: Of which ``crossing`` is true.
        dropped: Refused tracks frames by reason (``BadFramePolicy.SKIP``).
        dropped_geometry: Degenerate map elements left out, by layer (``lanes``,
            ``drivable_areas``, ``crosswalks``), summed over logs.
        timing: Per-frame stage times.
        wall_s: Wall time of the annotation, s.
        skipped: Outputs left as they were (finished and current), not counted above.
        logs: Every log of the run in input order, done, skipped or failed.
    """

    inputs: list[str] = field(default_factory=list)
    outputs: list[str] = field(default_factory=list)
    frames: int = 0
    pedestrians: int = 0
    predictions: int = 0
    positives: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    dropped_geometry: dict[str, int] = field(default_factory=dict)
    timing: TimingStats = field(default_factory=TimingStats)
    wall_s: float = 0.0
    skipped: list[str] = field(default_factory=list)
    logs: list[LogOutcome] = field(default_factory=list)

    def merge(self, other: AnnotateSummary) -> None:
        """Add another log's summary (wall time is not summed: logs may run in parallel)."""
        self.inputs += other.inputs
        self.outputs += other.outputs
        self.frames += other.frames
        self.pedestrians += other.pedestrians
        self.predictions += other.predictions
        self.positives += other.positives
        self.dropped = dict(Counter(self.dropped) + Counter(other.dropped))
        self.dropped_geometry = {
            k: self.dropped_geometry.get(k, 0) + other.dropped_geometry.get(k, 0)
            for k in sorted({*self.dropped_geometry, *other.dropped_geometry})
        }
        self.timing.extend(other.timing)
        self.skipped += other.skipped
        self.logs += other.logs

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary with latency percentiles (ms)."""
        return {
            "inputs": self.inputs,
            "outputs": self.outputs,
            "frames": self.frames,
            "pedestrians": self.pedestrians,
            "predictions": self.predictions,
            "positives": self.positives,
            "dropped": self.dropped,
            "dropped_geometry": self.dropped_geometry,
            "latency": self.timing.summary(),
            "wall_s": self.wall_s,
            "frames_per_s": self.frames / self.wall_s if self.wall_s > 0 else float("nan"),
            "skipped": self.skipped,
            "logs": [o.to_dict() for o in self.logs],
        }


@dataclass(frozen=True)
class AnnotateFailure:
    """An input that could not be annotated; no output was left for it."""

    input: str
    error: str


def _records(f: IO[bytes], path: Path) -> Iterator[Any]:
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


def find_map(path: Path, map_topic: str) -> pb.LaneMap | None:
    """The first ``LaneMap`` on ``map_topic``, read as a stream (stops at the first)."""
    with open(path, "rb") as f:
        schemas: dict[int, str] = {}
        map_channels: set[int] = set()
        for record in _records(f, path):
            if isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                if record.topic == map_topic and schemas.get(record.schema_id) == MAP_SCHEMA:
                    map_channels.add(record.id)
            elif isinstance(record, Message) and record.channel_id in map_channels:
                lane_map = pb.LaneMap()
                try:
                    lane_map.ParseFromString(record.data)
                except DecodeError as exc:
                    raise GraphsimInputError(f"{path}: LaneMap on '{map_topic}' does not decode: {exc}") from exc
                return lane_map
    return None


class _Output:
    """An mcap writer on ``<path>.partial``, renamed into place by :meth:`close`."""

    def __init__(self, path: Path, profile: str, chunk_size: int) -> None:
        self.path = path
        self._tmp = partial_path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self._tmp, "wb")  # noqa: SIM115 - closed in close()/abort()
        self.writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self.writer.start(profile=profile)

    def close(self) -> None:
        self.writer.finish()
        self._file.close()
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        self._file.close()
        self._tmp.unlink(missing_ok=True)


class _LogAnnotator:
    """Copies one log record by record and adds the prediction channels."""

    def __init__(
        self,
        path: Path,
        out: _Output,
        state: VehicleState,
        options: AnnotateOptions,
        lane_map: pb.LaneMap,
        progress: Callable[[int], None] | None,
        codec: Any = None,
    ) -> None:
        self.path = path
        self.codec = codec  # a Ros2TracksCodec for ROS 2 bags, else None (graphsim.v1)
        self.out = out
        self.options = options
        self.state = state
        self.lane_map = lane_map
        self.schema_ids: dict[int, int] = {}  # input schema id -> output
        self.channel_ids: dict[int, int] = {}  # input channel id -> output
        self.tracks_channels: set[int] = set()
        self.schema_names: dict[int, str] = {}
        self.extra_channels: dict[str, int] = {}
        self.sequence: Counter[int] = Counter()
        self.summary = AnnotateSummary(inputs=[str(path)])
        self.progress = progress
        # Distinct ids: memory grows with the pedestrians of the log, not with its length.
        self.pedestrian_ids: set[str] = set()
        self.index = 0
        self.map_drawn = False

    def _extra_channel(self, topic: str, descriptor: Any) -> int:
        if topic not in self.extra_channels:
            schema = self.out.writer.register_schema(
                name=descriptor.full_name, encoding="protobuf", data=file_descriptor_set(descriptor)
            )
            self.extra_channels[topic] = self.out.writer.register_channel(
                topic=topic, message_encoding="protobuf", schema_id=schema
            )
        return self.extra_channels[topic]

    def _write_extra(self, topic: str, message: Any, log_time: int, publish_time: int) -> None:
        channel = self._extra_channel(topic, message.DESCRIPTOR)
        self.out.writer.add_message(
            channel_id=channel,
            log_time=log_time,
            data=message.SerializeToString(deterministic=True),
            publish_time=publish_time,
            sequence=self.sequence[channel],
        )
        self.sequence[channel] += 1

    def copy(self, record: Any) -> None:
        """Copy one input record; answer it if it is a tracks message."""
        w = self.out.writer
        if isinstance(record, Schema):
            if record.id not in self.schema_ids:  # schemas repeat in the summary section
                self.schema_ids[record.id] = w.register_schema(record.name, record.encoding, record.data)
                self.schema_names[record.id] = record.name
                if self.codec is not None:
                    self.codec.on_schema(record.id, record.name, record.encoding, record.data)
        elif isinstance(record, Channel):
            if record.id in self.channel_ids:
                return
            if self.codec is not None:
                if self.codec.on_channel(record.id, record.topic, record.message_encoding, record.schema_id):
                    self.tracks_channels.add(record.id)
                self.channel_ids[record.id] = w.register_channel(
                    topic=record.topic,
                    message_encoding=record.message_encoding,
                    schema_id=self.schema_ids.get(record.schema_id, 0),
                    metadata=dict(record.metadata),
                )
                return
            reserved = {TOPIC_CROSSING} | ({TOPIC_SCENE, TOPIC_SCENE_MAP} if self.options.foxglove else set())
            if record.topic in reserved:
                raise GraphsimInputError(
                    f"{self.path}: already has a channel '{record.topic}'; annotate the original log"
                )
            self.channel_ids[record.id] = w.register_channel(
                topic=record.topic,
                message_encoding=record.message_encoding,
                schema_id=self.schema_ids.get(record.schema_id, 0),
                metadata=dict(record.metadata),
            )
            if record.topic == self.options.tracks_topic:
                if self.schema_names.get(record.schema_id) != TRACKS_SCHEMA:
                    raise GraphsimInputError(
                        f"{self.path}: channel '{record.topic}' has schema "
                        f"'{self.schema_names.get(record.schema_id)}', expected '{TRACKS_SCHEMA}'"
                    )
                self.tracks_channels.add(record.id)
        elif isinstance(record, Message):
            self.index += 1
            if record.channel_id not in self.channel_ids:
                raise GraphsimInputError(
                    f"{self.path}: message {self.index} refers to unknown channel {record.channel_id}"
                )
            w.add_message(
                channel_id=self.channel_ids[record.channel_id],
                log_time=record.log_time,
                data=record.data,
                publish_time=record.publish_time,
                sequence=record.sequence,
            )
            if record.channel_id in self.tracks_channels:
                self._answer(record)  # answered or refused: one tracks frame done either way
                if self.progress is not None:
                    self.progress(1)
            elif self.codec is not None and record.channel_id in self.codec.channels:
                try:
                    self.codec.observe(record.channel_id, record.data, self._where(record))
                except GraphsimInputError as exc:
                    self._refuse(str(exc), "malformed_ego")
        elif isinstance(record, Attachment):
            w.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)
        elif isinstance(record, Metadata):
            w.add_metadata(record.name, dict(record.metadata))
        # Header, indexes, statistics, data end and footer are regenerated by the writer.

    def _where(self, record: Message) -> str:
        topic = self.codec.channels[record.channel_id].topic if self.codec is not None else self.options.tracks_topic
        return f"{self.path}: message {self.index} on '{topic}' at log time {record.log_time}"

    def _answer(self, record: Message) -> None:
        start = time.perf_counter()
        where = self._where(record)
        if self.codec is not None:
            try:
                msg = self.codec.decode(record.channel_id, record.data, where)
            except GraphsimInputError as exc:
                self._refuse(str(exc), "malformed")
                return
        else:
            msg = pb.TrackedObjects()
            try:
                msg.ParseFromString(record.data)
            except DecodeError as exc:
                self._refuse(f"{where}: does not decode: {exc}", "malformed")
                return
        parse_ms = (time.perf_counter() - start) * 1e3
        try:
            predictions = self.state.update(msg)
        except FrameRejectedError as exc:
            self._refuse(f"{where}: {exc}", exc.reason.value)
            return
        t0 = time.perf_counter()
        if self.codec is not None:
            self.codec.write_predictions(self.out.writer, predictions, record.log_time, record.publish_time)
        else:
            self._write_extra(TOPIC_CROSSING, predictions, record.log_time, record.publish_time)
        encode_ms = (time.perf_counter() - t0) * 1e3
        if self.options.foxglove:
            self._draw(msg, predictions, record)
        timing = self.state.last_timing
        self.summary.timing.add(
            replace(timing, decode_ms=timing.decode_ms + parse_ms, encode_ms=timing.encode_ms + encode_ms)
        )
        self.summary.frames += 1
        self.summary.predictions += len(predictions.pedestrians)
        self.summary.positives += sum(1 for p in predictions.pedestrians if p.crossing)
        self.pedestrian_ids.update(o.track_id for o in msg.objects if o.category == pb.PEDESTRIAN)

    def _draw(self, msg: pb.TrackedObjects, predictions: pb.CrossingPredictions, record: Message) -> None:
        if not self.map_drawn:
            self._write_extra(
                TOPIC_SCENE_MAP, map_scene(self.lane_map, msg.timestamp_ns), record.log_time, record.publish_time
            )
            self.map_drawn = True
        scene = pedestrian_scene(msg, predictions, threshold=self.state.predictor.threshold)
        self._write_extra(TOPIC_SCENE, scene, record.log_time, record.publish_time)

    def _refuse(self, message: str, reason: str) -> None:
        if self.options.bad_frames is BadFramePolicy.FAIL:
            raise GraphsimInputError(message)
        self.summary.dropped[reason] = self.summary.dropped.get(reason, 0) + 1


def annotate_file(
    input_path: str | Path,
    output_path: str | Path,
    options: AnnotateOptions | None = None,
    predictor: Predictor | None = None,
    progress: Callable[[int], None] | None = None,
) -> AnnotateSummary:
    """Annotate one log.

    Args:
        input_path: The input ``.mcap``.
        output_path: The output ``.mcap`` (written via ``<output>.partial``).
        options: Annotation options (defaults: shipped model, ``/graphsim/tracks``).
        predictor: A loaded model to reuse (else loaded from ``options.model_path``).
        progress: Called with 1 after each tracks frame (answered or skipped).

    Raises:
        GraphsimInputError: Unreadable, truncated or corrupt input, no lane map, a refused
            frame under ``BadFramePolicy.FAIL``, every tracks frame refused under
            ``BadFramePolicy.SKIP`` (a log with no prediction at all); no output file is left behind.
    """
    options = options or AnnotateOptions()
    src, dst = Path(input_path), Path(output_path)
    if not src.is_file():
        raise GraphsimInputError(f"{src}: no such file")
    if dst.exists() and dst.resolve() == src.resolve():
        raise GraphsimInputError(f"{src}: output path is the input itself")
    start = time.perf_counter()
    predictor = predictor or Predictor(options.model_path, intra_op_threads=options.intra_op_threads)
    codec = _ros2_codec(src, options)
    if codec is not None:
        lane_map, map_source = codec.lane_map, options.ros2.map_file
    else:
        lane_map, map_source = find_map(src, options.map_topic), f"LaneMap on '{options.map_topic}'"
        if lane_map is None:
            raise GraphsimInputError(
                f"{src}: no graphsim.v1.LaneMap on '{options.map_topic}'; predictions need the map"
            )
    try:
        state = VehicleState(predictor, lane_map, options.state)
    except GraphsimInputError as exc:
        raise GraphsimInputError(f"{src}: {map_source}: {exc}") from exc
    with open(src, "rb") as raw:
        f = HashingReader(raw)  # the input's SHA-256 for the provenance record, in the same pass
        records = _records(f, src)  # type: ignore[arg-type]  # read() and tell() are all it needs
        header = next(records, None)
        if not isinstance(header, Header):
            raise GraphsimInputError(f"{src}: mcap has no header record")
        out = _Output(dst, header.profile, options.chunk_size)
        try:
            annotator = _LogAnnotator(src, out, state, options, lane_map, progress, codec)
            for record in records:
                annotator.copy(record)
            if not annotator.tracks_channels:
                if codec is not None:
                    raise GraphsimInputError(f"{src}: no channel '{codec.tracks_topic}' with Autoware TrackedObjects")
                raise GraphsimInputError(f"{src}: no channel '{options.tracks_topic}' with {TRACKS_SCHEMA} messages")
            dropped = annotator.summary.dropped
            if annotator.summary.frames == 0 and dropped:
                reasons = ", ".join(f"{k} {v}" for k, v in sorted(dropped.items()))
                raise GraphsimInputError(
                    f"{src}: every one of the {sum(dropped.values())} tracks frames on '{options.tracks_topic}' "
                    f"was refused ({reasons}); the log has no prediction"
                )
            record = make_provenance(
                f.hexdigest_to_end(), predictor.model_path, predictor.model_id, options.output_settings()
            )
            out.writer.add_metadata(RECORD_NAME, record.to_metadata())
            out.close()
        except BaseException:
            out.abort()
            raise
    summary = annotator.summary
    summary.pedestrians = len(annotator.pedestrian_ids)
    summary.dropped_geometry = drop_degenerate(lane_map)[1].as_counts()
    summary.outputs = [str(dst)]
    summary.wall_s = time.perf_counter() - start
    return summary


def _ros2_codec(path: Path, options: AnnotateOptions) -> Any:
    """The ROS 2 codec for a bag of profile ``ros2``, else ``None`` (a graphsim log).

    Raises:
        GraphsimInputError: A ROS 2 bag without ROS 2 options (no map), or a graphsim log with them.
    """
    with open(path, "rb") as f:
        header = next(_records(f, path), None)
    if not isinstance(header, Header):
        raise GraphsimInputError(f"{path}: mcap has no header record")
    if header.profile != "ros2":
        if options.ros2 is not None:
            raise GraphsimInputError(
                f"{path}: a graphsim log (profile '{header.profile}') carries its own map; --map is for ROS 2 bags"
            )
        return None
    if options.ros2 is None:
        raise GraphsimInputError(f"{path}: a ROS 2 bag needs the Lanelet2 map (--map MAP.osm)")
    from graphsim.runtime.ros2.bag import Ros2TracksCodec

    foxglove = (TOPIC_SCENE, TOPIC_SCENE_MAP) if options.foxglove else ()
    return Ros2TracksCodec(path, options.ros2, foxglove)


def output_paths(inputs: Sequence[str | Path], out: str | Path) -> list[Path]:
    """Where each input's annotated log goes.

    One input: ``out`` is the output file, or a directory (existing, or ending in a separator)
    that receives a file of the input's name. Several inputs: ``out`` is a directory.

    Raises:
        GraphsimInputError: Two inputs with the same name, or an output equal to its input.
    """
    out_s = str(out)
    out = Path(out)
    srcs = [Path(p) for p in inputs]
    if not srcs:
        raise GraphsimInputError("no input logs given")
    as_dir = len(srcs) > 1 or out.is_dir() or out_s.endswith(os.sep)
    if len(srcs) > 1 and out.exists() and not out.is_dir():
        raise GraphsimInputError(f"{out}: several inputs need an output directory, not a file")
    dsts = [out / s.name for s in srcs] if as_dir else [out]
    names = [d.resolve() for d in dsts]
    if len(set(names)) != len(names):
        raise GraphsimInputError("two inputs share a file name; annotate them into different directories")
    for s, d in zip(srcs, dsts, strict=True):
        if s.resolve() == d.resolve():
            raise GraphsimInputError(f"{s}: output path is the input itself; choose another -o")
    return dsts


def _failure(src: str | Path, exc: Exception) -> AnnotateFailure:
    """An input's failure; an unexpected exception (a bug, not bad input) keeps its type in the text."""
    if isinstance(exc, GraphsimInputError):
        return AnnotateFailure(input=str(src), error=str(exc))
    return AnnotateFailure(input=str(src), error=f"{src}: internal error {type(exc).__name__}: {exc}")


def _annotate_one(
    src: str | Path,
    dst: str | Path,
    options: AnnotateOptions,
    predictor: Predictor | None = None,
    progress: Callable[[int], None] | None = None,
) -> AnnotateSummary | AnnotateFailure:
    """:func:`annotate_file` with failures as values, so one input never stops the others.

    Any exception counts (not only bad input): its output was already removed by
    :func:`annotate_file`, and the run still exits non-zero through the failure.
    """
    try:
        return annotate_file(src, dst, options, predictor=predictor, progress=progress)
    except Exception as exc:
        return _failure(src, exc)


def outcome_of_error(src: str | Path, dst: str | Path, exc: Exception) -> LogOutcome:
    """A ``FAILED`` outcome for an exception (a bad input's message, else ``internal error <type>``)."""
    return LogOutcome(str(src), str(dst), LogStatus.FAILED, _failure(src, exc).error)


LogResult = tuple[LogOutcome, AnnotateSummary | None]  # the summary of a log that was annotated


def run_log(
    src: str | Path,
    dst: str | Path,
    options: AnnotateOptions,
    predictor: Predictor,
    resume: bool = True,
    progress: Callable[[int], None] | None = None,
) -> LogResult:
    """One log of a run, the same in this process, a pool worker or a Ray task.

    A ``<dst>.partial`` left by a killed run is removed first (a run owns its outputs). With
    ``resume``, an output that is finished and current (:func:`graphsim.runtime.apps.provenance.stale_reason`)
    is kept and the log skipped; else it is annotated. Never raises on a bad log (the outcome
    says ``FAILED`` with the error); ``KeyboardInterrupt`` and ``TerminatedError`` pass through.
    """
    try:
        partial_path(Path(dst)).unlink(missing_ok=True)  # left by a killed run
        reason: str | None = "overwrite asked"
        if resume:
            reason = stale_reason(
                Path(dst), Path(src), predictor.model_path, predictor.model_id, options.output_settings()
            )
            if reason is None:
                return LogOutcome(str(src), str(dst), LogStatus.SKIPPED), None
    except OSError as exc:  # e.g. an unreadable input: annotating it names the file
        reason = f"could not check the output: {exc.strerror or exc}"
    except Exception as exc:
        return outcome_of_error(src, dst, exc), None
    result = _annotate_one(src, dst, options, predictor=predictor, progress=progress)
    if isinstance(result, AnnotateFailure):
        return LogOutcome(str(src), str(dst), LogStatus.FAILED, result.error), None
    return LogOutcome(str(src), str(dst), LogStatus.DONE, reason or ""), result


@functools.lru_cache(maxsize=4)
def cached_predictor(model_path: str | None, intra_op_threads: int) -> Predictor:
    """One loaded model per (model, threads) and process, reused by every log a worker runs."""
    return Predictor(model_path, intra_op_threads=intra_op_threads)


def _pool_task(src: str, dst: str, options: AnnotateOptions, resume: bool) -> LogResult:
    """A log in a pool worker (started with :func:`die_with_parent`)."""
    with worker_task():
        try:
            predictor = cached_predictor(options.model_path, options.intra_op_threads)
        except Exception as exc:
            return outcome_of_error(src, dst, exc), None
        return run_log(src, dst, options, predictor, resume)


def _count_frames(path: Path, topic: str) -> int | None:
    """Messages on ``topic`` per the log's summary statistics (the progress bar's total), else ``None``."""
    from graphsim.runtime.apps.replay import count_messages

    return count_messages(path, topic)


def _run_pool(
    srcs: Sequence[str], dsts: Sequence[Path], options: AnnotateOptions, workers: int, resume: bool, show_progress: bool
) -> list[LogResult]:
    """Logs on a spawn process pool whose workers stop with this process.

    On any exception here (Ctrl-C, SIGTERM as ``TerminatedError``) the queued logs are cancelled
    and the workers get SIGTERM, which unwinds their log and removes its ``.partial``; a worker
    that has not exited after a grace period is killed and its partial removed from here.
    """
    from tqdm import tqdm

    before = set(multiprocessing.active_children())
    results: dict[int, LogResult] = {}
    pool = concurrent.futures.ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=die_with_parent,
        initargs=(os.getpid(),),
    )
    try:
        with tqdm(total=len(dsts), unit="log", desc="annotate", disable=not show_progress) as bar:
            futures = {
                pool.submit(_pool_task, s, str(d), options, resume): i
                for i, (s, d) in enumerate(zip(srcs, dsts, strict=True))
            }
            for future in concurrent.futures.as_completed(futures):
                i = futures[future]
                try:
                    results[i] = future.result()
                except Exception as exc:  # the worker process died (e.g. killed for memory)
                    results[i] = outcome_of_error(srcs[i], dsts[i], exc), None
                bar.update(1)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        stop_processes(set(multiprocessing.active_children()) - before)
        for i, d in enumerate(dsts):
            if i not in results:
                partial_path(d).unlink(missing_ok=True)
        raise
    finally:
        pool.shutdown(wait=True)
    return [results[i] for i in range(len(dsts))]


def _run_here(
    srcs: Sequence[str], dsts: Sequence[Path], options: AnnotateOptions, resume: bool, show_progress: bool
) -> list[LogResult]:
    from tqdm import tqdm

    predictor = cached_predictor(options.model_path, options.intra_op_threads)
    results = []
    for src, dst in zip(srcs, dsts, strict=True):
        topic = options.ros2.tracks_topic if options.ros2 is not None else options.tracks_topic
        frames = _count_frames(Path(src), topic) if show_progress else None
        with tqdm(total=frames, unit="frame", desc=Path(src).name, disable=not show_progress) as bar:
            results.append(run_log(src, dst, options, predictor, resume, progress=bar.update))
    return results


def annotate_many(
    inputs: Sequence[str | Path],
    out: str | Path,
    options: AnnotateOptions | None = None,
    workers: int | None = None,
    show_progress: bool = True,
    engine: Engine = Engine.PROCESSES,
    resume: bool = True,
    ray_address: str | None = None,
    cpus_per_task: int = 1,
) -> tuple[AnnotateSummary, list[AnnotateFailure]]:
    """Annotate several logs, skipping those whose output is finished and current.

    Args:
        inputs: Input logs.
        out: See :func:`output_paths`.
        options: Annotation options.
        workers: ``Engine.PROCESSES`` pool size; ``None``: min(inputs, CPU count); 1 runs in
            this process. ``Engine.RAY``: the CPUs of a local Ray (``None``: all), ignored
            with ``ray_address``.
        show_progress: A tqdm bar (frames for one input or one worker, logs otherwise).
        engine: :class:`Engine`.
        resume: Keep outputs that are finished and current (see :func:`run_log`); ``False``
            redoes every log.
        ray_address: ``Engine.RAY``: an existing cluster (``ray://host:10001``, ``auto``);
            ``None`` starts a local Ray.
        cpus_per_task: ``Engine.RAY``: CPUs per log, also its onnxruntime intra-op threads.

    Returns:
        The merged summary of the logs annotated (``logs`` lists every log), and the failures.

    Raises:
        GraphsimInputError: The model cannot be loaded or the output paths are invalid (before
            any log is touched).
        MissingExtraError: ``Engine.RAY`` without ``graphsim[fleet]``.
    """
    options = options or AnnotateOptions()
    dsts = output_paths(inputs, out)
    srcs = [str(s) for s in inputs]
    start = time.perf_counter()
    if engine is Engine.RAY:
        from graphsim.runtime.apps.fleet import annotate_on_ray

        cached_predictor(options.model_path, 1)  # fail fast, before a cluster is started or reached
        results = annotate_on_ray(
            srcs,
            dsts,
            options,
            address=ray_address,
            num_cpus=workers,
            cpus_per_task=cpus_per_task,
            resume=resume,
            show_progress=show_progress,
        )
    else:
        cached_predictor(options.model_path, options.intra_op_threads)  # fail fast
        workers = min(len(dsts), os.cpu_count() or 1) if workers is None else max(1, workers)
        if workers == 1 or len(dsts) == 1:
            results = _run_here(srcs, dsts, options, resume, show_progress)
        else:
            results = _run_pool(srcs, dsts, options, workers, resume, show_progress)
    total = AnnotateSummary()
    for outcome, summary in results:
        if summary is not None:
            total.merge(summary)
        if outcome.status is LogStatus.SKIPPED:
            total.skipped.append(outcome.output)
        total.logs.append(outcome)
    total.wall_s = time.perf_counter() - start
    failures = [AnnotateFailure(o.input, o.detail) for o in total.logs if o.status is LogStatus.FAILED]
    return total, failures


def format_summary(summary: AnnotateSummary, failures: Sequence[AnnotateFailure]) -> str:
    """Human-readable summary lines."""
    lat = summary.timing.summary()
    lines = [
        f"logs: {len(summary.outputs)} annotated, {len(summary.skipped)} skipped (output current), "
        f"{len(failures)} failed",
        f"frames: {summary.frames}  pedestrians: {summary.pedestrians}  predictions: {summary.predictions}  "
        f"positives: {summary.positives}",
        "latency per frame (ms, median / p99): "
        + "  ".join(f"{k[:-3]} {v['median']:.3f} / {v['p99']:.3f}" for k, v in lat.items()),
    ]
    if summary.wall_s > 0:
        lines.append(f"throughput: {summary.frames / summary.wall_s:.1f} frames/s over {summary.wall_s:.2f} s")
    if summary.dropped:
        lines.append("dropped frames: " + ", ".join(f"{k} {v}" for k, v in sorted(summary.dropped.items())))
    lines += [f"  -> {o}" for o in summary.outputs]
    lines += [f"  == {o} (current, skipped)" for o in summary.skipped]
    lines += [f"FAILED: {f.error}" for f in failures]  # the error names the file
    return "\n".join(lines)
