"""What ``graphsim annotate`` is asked and what it reports.

Owns :class:`AnnotateOptions` (with :class:`BadFramePolicy` and :class:`Engine`), a log's
:class:`LogOutcome` and :class:`LogStatus`, the run's :class:`AnnotateSummary`,
:class:`AnnotateFailure` and :func:`format_summary`. The per-log annotator is
:mod:`graphsim.runtime.apps.annotate`; running many logs is :mod:`graphsim.runtime.apps.annotate_pool`.
"""

from __future__ import annotations

import enum
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from graphsim.runtime.common.configio import to_dict
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.common.timing import TimingStats
from graphsim.runtime.inference.state import StateConfig
from graphsim.runtime.io.mcap_log import TOPIC_MAP, TOPIC_TRACKS
from graphsim.runtime.ros2.options import Ros2Options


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

    @property
    def map_path(self) -> Path | None:
        """The map file a ROS 2 bag's predictions are made with (``None``: a graphsim log's map is
        inside it); provenance records it by content, not by path."""
        return None if self.ros2 is None else Path(self.ros2.map_file)

    def output_settings(self) -> dict[str, Any]:
        """The options that change the output bytes (the model and a ROS 2 map file are recorded by
        their hashes, so their paths are left out; so are onnxruntime threads: a rerun with another
        thread count reuses current outputs)."""
        ros2 = None if self.ros2 is None else {k: v for k, v in to_dict(self.ros2).items() if k != "map_file"}
        return {
            "tracks_topic": self.tracks_topic,
            "map_topic": self.map_topic,
            "foxglove": self.foxglove,
            "bad_frames": self.bad_frames.value,
            "state": to_dict(self.state),
            "chunk_size": self.chunk_size,
            "ros2": ros2,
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
