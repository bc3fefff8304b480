"""The crossing predictor: an onnxruntime session behind per-vehicle track history.

:class:`Predictor` wraps one exported model (its metadata sets the preprocessing config).
:class:`VehicleState` keeps one vehicle's track history and turns each incoming
``TrackedObjects`` frame into a ``CrossingPredictions`` message, running all pedestrians of
the frame through one session run.

Windows on the model's grid (``T = window_frames`` at ``frame_rate_hz``, 5 × 10 Hz by default):
for a frame at time ``t`` the grid is ``t - (T-1-k) / rate`` for ``k = 0..T-1``, so the last grid
frame is the incoming frame itself. Input at any rate is resampled onto that grid per track:

- positions are linearly interpolated between the track's observations that bracket a grid
  time; yaw, size and category are taken from the nearer of the two (a heading is not
  interpolated across the ±π cut, and sizes and classes are tracker estimates, not motion);
- a grid time up to ``edge_tolerance_s`` before a track's first or after its last observation
  holds that observation (timestamp jitter of a nominal 10 Hz input must not cost a frame);
- a gap between two observations of a track longer than ``max_gap_s`` (default the window
  duration, T / rate) restarts the track: observations before the gap are forgotten;
- a pedestrian gets a prediction only when it is present at all T grid times and in the
  incoming frame; until then it has no entry in the output message (documented behaviour,
  not an error). The ego must be present at all T grid times for any prediction.

Without a lane map a state keeps history but predicts nothing (the map is an input of the
graph, and there is no honest default for it).
"""

from __future__ import annotations

import enum
import importlib.resources
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort
from google.protobuf.message import DecodeError

from graphsim.runtime import PREPROCESS_VERSION
from graphsim.runtime.errors import GraphsimInputError
from graphsim.runtime.inputs import INPUT_NAMES, OUTPUT_NAME, GraphInputs, ModelMetadata
from graphsim.runtime.proto import pb
from graphsim.runtime.timing import StageTimes
from graphsim.runtime.tracks import Category, Frame, Window, frame_from_proto

DEFAULT_MODEL_RESOURCE = ("models", "graphsim_default.onnx")


def default_model_path() -> Path:
    """Path of the shipped default model inside the installed package (may not exist yet)."""
    resource = importlib.resources.files("graphsim.runtime").joinpath(*DEFAULT_MODEL_RESOURCE)
    return Path(str(resource))


class Predictor:
    """One exported Graph-SIM (or baseline) ONNX model on an onnxruntime CPU session.

    Args:
        model_path: The ``.onnx`` file; ``None`` loads the shipped default
            (``graphsim/runtime/models/graphsim_default.onnx``).
        intra_op_threads: onnxruntime intra-op threads (1: one core, the deployment target).

    Raises:
        GraphsimInputError: The file is missing or not a loadable model, lacks graphsim
            metadata, or was exported with another preprocessing version.
    """

    def __init__(self, model_path: str | Path | None = None, intra_op_threads: int = 1) -> None:
        path = default_model_path() if model_path is None else Path(model_path)
        if not path.is_file():
            what = "the shipped default model" if model_path is None else "model"
            raise GraphsimInputError(f"{what} file '{path}' does not exist")
        if intra_op_threads < 1:
            raise GraphsimInputError(f"intra_op_threads must be >= 1, got {intra_op_threads}")
        options = ort.SessionOptions()
        options.intra_op_num_threads = intra_op_threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        try:
            session = ort.InferenceSession(str(path), sess_options=options, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own untyped errors on bad files
            raise GraphsimInputError(f"{path}: not a loadable ONNX model: {exc}") from exc
        metadata = ModelMetadata.from_props(dict(session.get_modelmeta().custom_metadata_map), source=str(path))
        if metadata.preprocess_version != PREPROCESS_VERSION:
            raise GraphsimInputError(
                f"{path}: model was exported with preprocess_version {metadata.preprocess_version}, "
                f"this graphsim runtime implements preprocess_version {PREPROCESS_VERSION}; re-export the model"
            )
        names = {i.name for i in session.get_inputs()}
        missing = [n for n in INPUT_NAMES if n not in names]
        if missing or OUTPUT_NAME not in {o.name for o in session.get_outputs()}:
            raise GraphsimInputError(f"{path}: model lacks graphsim inputs {missing} or output '{OUTPUT_NAME}'")
        self.model_path = path
        self.metadata = metadata
        self._session = session

    @property
    def model_id(self) -> str:
        """The model's id, copied into every ``CrossingPredictions``."""
        return self.metadata.model_id

    @property
    def threshold(self) -> float:
        """``crossing = probability >= threshold``."""
        return self.metadata.threshold

    def predict(self, inputs: GraphInputs) -> np.ndarray:
        """Crossing probabilities of all targets in one session run.

        Args:
            inputs: The preprocessed targets of one frame (P >= 0).

        Returns:
            (P,) float32 probabilities in [0, 1], in ``inputs.target_track_ids`` order.
        """
        if inputs.num_targets == 0:
            return np.zeros(0, dtype=np.float32)
        (probability,) = self._session.run([OUTPUT_NAME], inputs.feeds())
        return np.asarray(probability, dtype=np.float32).reshape(inputs.num_targets)


class DropReason(enum.Enum):
    """Why :meth:`VehicleState.update` refused a frame (the stream counts drops by reason)."""

    MALFORMED = "malformed"  # undecodable bytes or a field that fails validation
    OVERSIZED = "oversized"  # more objects than StateConfig.max_objects_per_frame
    OUT_OF_ORDER = "out_of_order"  # timestamp before the last accepted frame's
    DUPLICATE = "duplicate"  # timestamp equal to the last accepted frame's


class FrameRejectedError(GraphsimInputError):
    """A frame refused by :meth:`VehicleState.update`; the state is unchanged.

    Attributes:
        reason: The :class:`DropReason`.
    """

    def __init__(self, message: str, reason: DropReason) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class StateConfig:
    """Bounds and history rules of one vehicle's :class:`VehicleState`.

    Attributes:
        max_objects_per_frame: Frames with more objects (ego excluded) are refused as ``OVERSIZED``.
        max_tracks: At most this many tracks are held; beyond it the least recently seen go.
            Must be >= ``max_objects_per_frame + 1`` so an accepted frame always fits.
        idle_timeout_s: A track unseen for longer than this (in frame time) is forgotten.
        max_gap_s: A longer gap between two observations of a track restarts it;
            ``None``: the model's window duration (T / rate).
        edge_tolerance_s: How far a grid time may lie outside a track's observations and still
            hold the nearest one; ``None``: a tenth of a grid period (10 ms at 10 Hz), enough
            for timestamp jitter, too little to duplicate a frame of faster input.
        max_buffered_frames: Cap on the recent frames kept for resampling (high-rate input).
        restart_after_backward_s: A frame more than this before the last accepted one means the
            source restarted: the history is cleared and the frame accepted. Smaller backward
            steps are ``OUT_OF_ORDER``. ``None``: never restart.
    """

    max_objects_per_frame: int = 2000
    max_tracks: int = 4096
    idle_timeout_s: float = 2.0
    max_gap_s: float | None = None
    edge_tolerance_s: float | None = None
    max_buffered_frames: int = 128
    restart_after_backward_s: float | None = 2.0

    def __post_init__(self) -> None:
        if self.max_objects_per_frame < 1:
            raise GraphsimInputError(f"max_objects_per_frame must be >= 1, got {self.max_objects_per_frame}")
        if self.max_tracks < self.max_objects_per_frame + 1:
            raise GraphsimInputError(
                f"max_tracks ({self.max_tracks}) must be >= max_objects_per_frame + 1 "
                f"({self.max_objects_per_frame + 1})"
            )
        if self.idle_timeout_s <= 0:
            raise GraphsimInputError(f"idle_timeout_s must be > 0, got {self.idle_timeout_s}")
        if self.max_gap_s is not None and self.max_gap_s <= 0:
            raise GraphsimInputError(f"max_gap_s must be > 0, got {self.max_gap_s}")
        if self.edge_tolerance_s is not None and self.edge_tolerance_s < 0:
            raise GraphsimInputError(f"edge_tolerance_s must be >= 0, got {self.edge_tolerance_s}")
        if self.max_buffered_frames < 2:
            raise GraphsimInputError(f"max_buffered_frames must be >= 2, got {self.max_buffered_frames}")
        if self.restart_after_backward_s is not None and self.restart_after_backward_s <= 0:
            raise GraphsimInputError(f"restart_after_backward_s must be > 0, got {self.restart_after_backward_s}")


@dataclass
class _Track:
    """One track's current continuous segment; a restarted track gets a new column."""

    column: int
    last_ns: int


@dataclass(frozen=True)
class _Buffered:
    """A committed frame and the segment column of each of its rows."""

    frame: Frame
    columns: np.ndarray  # (N,) int64


class VehicleState:
    """One vehicle's track history and its predictions, frame by frame.

    Args:
        predictor: The model (shared between vehicles; onnxruntime sessions are thread-safe).
        lane_map: The vehicle's lane map; ``None`` until :meth:`set_map` (no predictions meanwhile).
        config: History bounds and rules.

    Attributes:
        last_timing: Stage times of the latest :meth:`update` (accepted frames only).
        last_inputs: Model inputs of the latest accepted frame (``None`` if it had no targets).
        restarts: How many times a backward time jump reset the history.
    """

    def __init__(
        self, predictor: Predictor, lane_map: pb.LaneMap | None = None, config: StateConfig | None = None
    ) -> None:
        self.predictor = predictor
        self.config = config if config is not None else StateConfig()
        pre = predictor.metadata.preprocess
        self._window_frames = pre.window_frames
        self._period_ns = pre.frame_period_ns
        window_ns = self._window_frames * self._period_ns
        self._max_gap_ns = window_ns if self.config.max_gap_s is None else round(self.config.max_gap_s * 1e9)
        self._tolerance_ns = (
            self._period_ns // 10 if self.config.edge_tolerance_s is None else round(self.config.edge_tolerance_s * 1e9)
        )
        self._idle_ns = round(self.config.idle_timeout_s * 1e9)
        self._restart_ns = (
            None if self.config.restart_after_backward_s is None else round(self.config.restart_after_backward_s * 1e9)
        )
        self._preprocessor = None
        self._frames: deque[_Buffered] = deque()
        self._tracks: dict[str, _Track] = {}
        # Segment columns of live tracks -> track id; buffered rows of dead columns are ignored.
        self._live: dict[int, str] = {}
        self._next_column = 0
        self._last_ns: int | None = None
        self.last_timing = StageTimes()
        self.last_inputs: GraphInputs | None = None
        self.restarts = 0
        if lane_map is not None:
            self.set_map(lane_map)

    # --- public API -------------------------------------------------------------------------

    def set_map(self, lane_map: pb.LaneMap) -> None:
        """Use ``lane_map`` from the next frame on (history is kept).

        Raises:
            GraphsimInputError: The map has no lanes (an empty payload decodes to an empty map,
                which must not replace a real one) or fails the preprocessing's validation.
        """
        from graphsim.runtime.preprocess import Preprocessor

        if not lane_map.lanes:
            raise GraphsimInputError("the lane map has no lanes (field 'lanes')")
        self._preprocessor = Preprocessor(lane_map, self.predictor.metadata.preprocess)

    @property
    def has_map(self) -> bool:
        """Whether a lane map is set."""
        return self._preprocessor is not None

    @property
    def num_tracks(self) -> int:
        """Tracks currently held (ego included)."""
        return len(self._tracks)

    @property
    def last_timestamp_ns(self) -> int | None:
        """Timestamp of the latest accepted frame."""
        return self._last_ns

    def reset(self) -> None:
        """Forget all history (the map is kept)."""
        self._frames.clear()
        self._tracks.clear()
        self._live.clear()
        self._last_ns = None

    def update(self, msg: pb.TrackedObjects) -> pb.CrossingPredictions:
        """Accept one frame and predict for every pedestrian with a full window.

        Returns:
            ``CrossingPredictions`` stamped with the frame's ``timestamp_ns``; pedestrians with
            fewer than T grid frames of history are absent from it.

        Raises:
            FrameRejectedError: The frame is malformed, oversized, out of order or a duplicate;
                the state is exactly as before the call.
        """
        start = time.perf_counter()
        frame = self._accept(msg)
        return self._predict_frame(frame, start, serialise=False)[0]

    def update_bytes(self, data: bytes) -> bytes:
        """:meth:`update` on a serialised ``TrackedObjects``; returns the serialised answer.

        Decode and encode timings then include the protobuf parse and serialisation.

        Raises:
            FrameRejectedError: As :meth:`update`; undecodable bytes are ``MALFORMED``.
        """
        start = time.perf_counter()
        msg = pb.TrackedObjects()
        try:
            msg.ParseFromString(data)
        except DecodeError as exc:
            raise FrameRejectedError(
                f"tracks message of {len(data)} bytes does not decode: {exc}", DropReason.MALFORMED
            ) from exc
        frame = self._accept(msg)
        return self._predict_frame(frame, start, serialise=True)[1]

    # --- internals --------------------------------------------------------------------------

    def _accept(self, msg: pb.TrackedObjects) -> Frame:
        """Validate and order-check a frame, then commit it to the history."""
        cap = self.config.max_objects_per_frame
        if len(msg.objects) > cap:
            raise FrameRejectedError(
                f"frame {msg.timestamp_ns}: {len(msg.objects)} objects exceed the cap of {cap} (field 'objects')",
                DropReason.OVERSIZED,
            )
        try:
            frame = frame_from_proto(msg)
        except GraphsimInputError as exc:
            raise FrameRejectedError(str(exc), DropReason.MALFORMED) from exc
        t = frame.timestamp_ns
        if self._last_ns is not None:
            if t == self._last_ns:
                raise FrameRejectedError(f"frame {t}: duplicate field 'timestamp_ns'", DropReason.DUPLICATE)
            if t < self._last_ns:
                if self._restart_ns is not None and self._last_ns - t > self._restart_ns:
                    self.reset()
                    self.restarts += 1
                else:
                    raise FrameRejectedError(
                        f"frame {t}: field 'timestamp_ns' is before the last accepted frame {self._last_ns}",
                        DropReason.OUT_OF_ORDER,
                    )
        if self._frames and self._frames[-1].frame.track_ids[0] != frame.track_ids[0]:
            # A new ego id is a new perception session: its tracks are unrelated to the old ones.
            self.reset()
            self.restarts += 1
        self._commit(frame)
        return frame

    def _commit(self, frame: Frame) -> None:
        t = frame.timestamp_ns
        tracks, live = self._tracks, self._live
        columns = np.empty(frame.num_objects, dtype=np.int64)
        for row, tid in enumerate(frame.track_ids):
            track = tracks.get(tid)
            if track is None or t - track.last_ns > self._max_gap_ns:
                if track is not None:
                    del live[track.column]
                track = tracks[tid] = _Track(column=self._next_column, last_ns=t)
                live[track.column] = tid
                self._next_column += 1
            else:
                track.last_ns = t
            columns[row] = track.column
        stale = [tid for tid, tr in tracks.items() if t - tr.last_ns > self._idle_ns]
        if len(tracks) - len(stale) > self.config.max_tracks:
            by_age = sorted(tracks, key=lambda tid: tracks[tid].last_ns)
            stale = by_age[: len(tracks) - self.config.max_tracks]
        for tid in stale:
            del live[tracks.pop(tid).column]
        self._frames.append(_Buffered(frame, columns))
        # Keep one frame before the earliest grid time a gap may bridge, nothing older.
        horizon = t - (self._window_frames - 1) * self._period_ns - self._max_gap_ns
        while len(self._frames) > 2 and self._frames[1].frame.timestamp_ns <= horizon:
            self._frames.popleft()
        while len(self._frames) > self.config.max_buffered_frames:
            self._frames.popleft()
        self._last_ns = t

    def _predict_frame(self, frame: Frame, start: float, serialise: bool) -> tuple[pb.CrossingPredictions, bytes]:
        t_decoded = time.perf_counter()
        inputs = None
        if self._preprocessor is not None:
            window, targets = self._grid_window(frame)
            if targets:
                inputs = self._preprocessor.prepare(window, targets=targets)
        t_pre = time.perf_counter()
        probs = self.predictor.predict(inputs) if inputs is not None else np.zeros(0, dtype=np.float32)
        t_inf = time.perf_counter()
        self.last_inputs = inputs
        out = pb.CrossingPredictions(timestamp_ns=frame.timestamp_ns, model_id=self.predictor.model_id)
        if inputs is not None:
            threshold = self.predictor.threshold
            for tid, p in zip(inputs.target_track_ids, probs.tolist(), strict=True):
                out.pedestrians.add(track_id=tid, probability=p, crossing=p >= threshold)
        data = out.SerializeToString(deterministic=True) if serialise else b""
        t_end = time.perf_counter()
        self.last_timing = StageTimes(
            decode_ms=(t_decoded - start) * 1e3,
            preprocess_ms=(t_pre - t_decoded) * 1e3,
            inference_ms=(t_inf - t_pre) * 1e3,
            encode_ms=(t_end - t_inf) * 1e3,
        )
        return out, data

    def _grid_window(self, frame: Frame) -> tuple[Window, list[str]]:
        """Resample the buffered frames onto the model grid ending at ``frame``.

        Returns:
            The T-frame window and the pedestrians present at every grid time (in the
            incoming frame's order).
        """
        columns, times_ns, present, xy, yaw, size, category = self._aligned()
        grid_ns = frame.timestamp_ns - np.arange(self._window_frames - 1, -1, -1, dtype=np.int64) * self._period_ns
        present, xy, yaw, size = resample_window(times_ns, present, xy, yaw, size, grid_ns, self._tolerance_ns)
        # Tracks absent from the whole grid would only cost preprocessing time.
        keep = present.any(axis=0)
        keep[0] = True
        track_ids = tuple(self._live[c] for c in columns[keep].tolist())
        present = present[:, keep]
        window = Window(
            timestamps_ns=grid_ns,
            track_ids=track_ids,
            category=category[keep],
            present=present,
            xy_m=xy[:, keep],
            yaw_rad=yaw[:, keep],
            size_m=size[:, keep],
        )
        if not present[:, 0].all():
            return window, []
        column = {tid: i for i, tid in enumerate(track_ids)}
        full = present.all(axis=0)
        targets = [
            tid
            for tid, cat in zip(frame.track_ids[1:], frame.category[1:].tolist(), strict=True)
            if cat == Category.PEDESTRIAN and full[column[tid]]
        ]
        return window, targets

    def _aligned(
        self,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The buffered frames aligned on the live segment columns, the ego's first.

        Returns:
            columns (U,), timestamps_ns (F,), present (F, U), xy_m (F, U, 2), yaw_rad (F, U),
            size_m (F, U, 2), category (U,) (latest value).
        """
        buffered = list(self._frames)
        live = np.fromiter(self._live, dtype=np.int64, count=len(self._live))
        ego = self._tracks[buffered[-1].frame.track_ids[0]].column
        columns = np.concatenate([[ego], np.sort(live[live != ego])])
        order = np.argsort(columns)
        sorted_columns = columns[order]
        f, u = len(buffered), columns.size
        counts = [b.frame.num_objects for b in buffered]
        row_frame = np.repeat(np.arange(f), counts)
        row_column = np.concatenate([b.columns for b in buffered])
        at = np.minimum(np.searchsorted(sorted_columns, row_column), u - 1)
        rows = np.flatnonzero(sorted_columns[at] == row_column)  # rows of live segments
        fi, cols = row_frame[rows], order[at[rows]]
        present = np.zeros((f, u), dtype=bool)
        present[fi, cols] = True
        xy = np.zeros((f, u, 2))
        xy[fi, cols] = np.concatenate([b.frame.xy_m for b in buffered])[rows]
        yaw = np.zeros((f, u))
        yaw[fi, cols] = np.concatenate([b.frame.yaw_rad for b in buffered])[rows]
        size = np.zeros((f, u, 2))
        size[fi, cols] = np.concatenate([b.frame.size_m for b in buffered])[rows]
        # Category: each column's latest row (rows are in time order).
        latest = np.full(u, -1)
        np.maximum.at(latest, cols, np.arange(rows.size))
        row_category = np.concatenate([b.frame.category for b in buffered])[rows]
        category = np.where(latest >= 0, row_category[np.maximum(latest, 0)], 0).astype(np.int8)
        times_ns = np.fromiter((b.frame.timestamp_ns for b in buffered), dtype=np.int64, count=f)
        return columns, times_ns, present, xy, yaw, size, category


def resample_window(
    timestamps_ns: np.ndarray,
    present: np.ndarray,
    xy_m: np.ndarray,
    yaw_rad: np.ndarray,
    size_m: np.ndarray,
    grid_ns: np.ndarray,
    tolerance_ns: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Resample aligned track arrays onto grid times (rules in the module docstring).

    Args:
        timestamps_ns: (F,) strictly increasing observation frame times, ns.
        present: (F, U) bool, track u observed in frame f (and within its current segment).
        xy_m: (F, U, 2) positions, m.
        yaw_rad: (F, U) headings, rad.
        size_m: (F, U, 2) [length, width], m.
        grid_ns: (T,) increasing grid times, ns.
        tolerance_ns: Hold the first / last observation this far outside a track's span.

    Returns:
        present (T, U) bool, xy_m (T, U, 2), yaw_rad (T, U), size_m (T, U, 2); 0 where absent.
    """
    f, u = present.shape
    idx = np.arange(f)[:, None]
    # prev[f, u]: last observed frame <= f (-1 none); nxt[f, u]: first observed frame >= f (f none).
    prev = np.maximum.accumulate(np.where(present, idx, -1), axis=0)
    nxt = np.minimum.accumulate(np.where(present, idx, f)[::-1], axis=0)[::-1]
    # Frame at or before each grid time, and the one after it.
    at = np.searchsorted(timestamps_ns, grid_ns, side="right") - 1  # (T,)
    cols = np.arange(u)[None, :]
    before = np.where(at[:, None] >= 0, prev[np.clip(at, 0, f - 1)], -1)  # (T, U)
    after_row = np.clip(at + 1, 0, f - 1)
    after = np.where((at[:, None] + 1) < f, nxt[after_row], f)
    # An observation exactly at the grid time is its own bracket.
    exact = (before >= 0) & (timestamps_ns[np.clip(before, 0, f - 1)] == grid_ns[:, None])
    after = np.where(exact, before, after)
    has_b = before >= 0
    has_a = after < f
    tb = timestamps_ns[np.clip(before, 0, f - 1)]
    ta = timestamps_ns[np.clip(after, 0, f - 1)]
    g = grid_ns[:, None]
    both = has_b & has_a
    hold_b = has_b & ~has_a & (g - tb <= tolerance_ns)
    hold_a = has_a & ~has_b & (ta - g <= tolerance_ns)
    out_present = both | hold_b | hold_a
    b = np.clip(before, 0, f - 1)
    a = np.where(has_a, np.clip(after, 0, f - 1), b)
    b = np.where(has_b, b, a)
    span = (ta - tb).astype(np.float64)
    w = np.where(both & (span > 0), (g - tb) / np.where(span > 0, span, 1.0), 0.0)
    w = np.where(hold_a, 1.0, w)
    xy = xy_m[b, cols] * (1.0 - w)[..., None] + xy_m[a, cols] * w[..., None]
    near = np.where(w > 0.5, a, b)
    yaw = yaw_rad[near, cols]
    size = size_m[near, cols]
    xy[~out_present] = 0.0
    yaw = np.where(out_present, yaw, 0.0)
    size[~out_present] = 0.0
    return out_present, xy, yaw, size


def predictions_by_track(msg: pb.CrossingPredictions) -> dict[str, float]:
    """``{track_id: probability}`` of a predictions message."""
    return {p.track_id: p.probability for p in msg.pedestrians}
