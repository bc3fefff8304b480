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
skips the logs whose output is finished and current and redoes the rest.

This module owns one log (:func:`annotate_file`); options and summaries live in
:mod:`graphsim.runtime.apps.annotate_options`, many logs (resume, process pool) in
:mod:`graphsim.runtime.apps.annotate_pool`, Ray in :mod:`graphsim.runtime.apps.fleet`.
"""

from __future__ import annotations

import os
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from google.protobuf.message import DecodeError
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from graphsim.runtime.apps.annotate_options import (
    AnnotateOptions,
    AnnotateSummary,
    BadFramePolicy,
)
from graphsim.runtime.apps.provenance import RECORD_NAME, HashingReader, make_provenance
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.inference.state import FrameRejectedError, VehicleState
from graphsim.runtime.io.foxglove_scene import TOPIC_SCENE, TOPIC_SCENE_MAP, map_scene, pedestrian_scene
from graphsim.runtime.io.mcap_log import (
    TOPIC_CROSSING,
    TRACKS_SCHEMA,
    file_descriptor_set,
    iter_records,
    partial_path,
    read_map,
)
from graphsim.runtime.lanes.degenerate import drop_degenerate
from graphsim.runtime.proto import pb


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
    lane_map, map_source = _lane_map(src, options, codec)
    try:
        state = VehicleState(predictor, lane_map, options.state)
    except GraphsimInputError as exc:
        raise GraphsimInputError(f"{src}: {map_source}: {exc}") from exc
    with open(src, "rb") as raw:
        f = HashingReader(raw)  # the input's SHA-256 for the provenance record, in the same pass
        records = iter_records(f, src)  # type: ignore[arg-type]  # read() and tell() are all it needs
        header = next(records, None)
        if not isinstance(header, Header):
            raise GraphsimInputError(f"{src}: mcap has no header record")
        out: _Output | None = None
        try:
            out = _Output(dst, header.profile, options.chunk_size)
            annotator = _LogAnnotator(src, out, state, options, lane_map, progress, codec)
            for record in records:
                annotator.copy(record)
            _check_answered(src, annotator, options, codec)
            record = make_provenance(
                f.hexdigest_to_end(),
                predictor.model_path,
                predictor.model_id,
                options.output_settings(),
                options.map_path,
            )
            out.writer.add_metadata(RECORD_NAME, record.to_metadata())
            out.close()
        except BaseException:
            if out is not None:
                out.abort()
            # A stop (Ctrl-C, SIGTERM) can land while the output is being opened, before there is
            # an object to abort: the partial file exists from the open on.
            partial_path(dst).unlink(missing_ok=True)
            raise
    summary = annotator.summary
    summary.pedestrians = len(annotator.pedestrian_ids)
    summary.dropped_geometry = drop_degenerate(lane_map)[1].as_counts()
    summary.outputs = [str(dst)]
    summary.wall_s = time.perf_counter() - start
    return summary


def _lane_map(src: Path, options: AnnotateOptions, codec: Any) -> tuple[pb.LaneMap, str]:
    """The log's lane map and where it came from (for error messages): the ROS 2 options' map
    for a bag, else the ``LaneMap`` on ``options.map_topic``.

    Raises:
        GraphsimInputError: A graphsim log without a lane map.
    """
    if codec is not None:
        return codec.lane_map, options.ros2.map_file
    lane_map = read_map(src, options.map_topic)
    if lane_map is None:
        raise GraphsimInputError(f"{src}: no graphsim.v1.LaneMap on '{options.map_topic}'; predictions need the map")
    return lane_map, f"LaneMap on '{options.map_topic}'"


def _check_answered(src: Path, annotator: _LogAnnotator, options: AnnotateOptions, codec: Any) -> None:
    """Refuse a copied log that had no tracks channel, or whose every tracks frame was refused.

    Raises:
        GraphsimInputError: Naming the log and the topic (and the refusal reasons).
    """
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


def _ros2_codec(path: Path, options: AnnotateOptions) -> Any:
    """The ROS 2 codec for a bag of profile ``ros2``, else ``None`` (a graphsim log).

    Raises:
        GraphsimInputError: A ROS 2 bag without ROS 2 options (no map), or a graphsim log with them.
    """
    with open(path, "rb") as f:
        header = next(iter_records(f, path), None)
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
