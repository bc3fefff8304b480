"""One vehicle's state: track history in, ``CrossingPredictions`` out, and why a frame is refused.

Owns :class:`DropReason` (every reason a frame or message is dropped, by the state and by the
stream), :class:`FrameRejectedError`, :class:`StateConfig` (history bounds), :class:`AcceptedFrame`
and :class:`VehicleState`, which turns each incoming ``TrackedObjects`` frame into a
``CrossingPredictions`` message, running all pedestrians of the frame through one
:class:`~graphsim.runtime.inference.predictor.Predictor` session run.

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

The history's storage and the resampling live in :mod:`graphsim.runtime.inference.history`.

Without a lane map a state keeps history but predicts nothing (the map is an input of the
graph, and there is no honest default for it).
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from google.protobuf.message import DecodeError

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.common.timing import StageTimes
from graphsim.runtime.inference.history import HistoryRules, TrackHistory
from graphsim.runtime.inference.predictor import Predictor, require_finite
from graphsim.runtime.preprocessing.inputs import GraphInputs
from graphsim.runtime.preprocessing.tracks import Frame, FrameFields, fields_of_proto, validated_frame
from graphsim.runtime.proto import pb

if TYPE_CHECKING:
    from graphsim.runtime.preprocessing.preprocessor import Preprocessor


class DropReason(enum.Enum):
    """Why a frame or message was dropped: :meth:`VehicleState.update` refuses with ``MALFORMED``,
    ``OVERSIZED``, ``OUT_OF_ORDER`` and ``DUPLICATE``; the stream adds the reasons of its queues and
    maps (the keys of its status ``dropped`` mapping)."""

    QUEUE_FULL = "queue_full"  # the worker was ``queue_size`` messages or ``max_queued_bytes`` behind
    SHED = "shed"  # more than ``max_waiting_frames`` of the vehicle waited: its oldest was dropped unread
    PAYLOAD_TOO_LARGE = "payload_too_large"  # more than ``max_payload_bytes``
    MALFORMED = "malformed"  # undecodable bytes or a field that fails validation (NaN, missing ego, ...)
    OVERSIZED = "oversized"  # more objects than StateConfig.max_objects_per_frame
    OUT_OF_ORDER = "out_of_order"  # timestamp before the last accepted frame's
    DUPLICATE = "duplicate"  # timestamp equal to the last accepted frame's
    BAD_MAP = "bad_map"  # a map message that does not decode or fails validation
    INTERNAL_ERROR = "internal_error"  # an unexpected exception (logged with its traceback)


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


@dataclass(frozen=True)
class AcceptedFrame:
    """A frame committed to a :class:`VehicleState`'s history, not yet answered.

    Attributes:
        frame: The validated frame.
        slots: (N,) int64 history slot of each of its rows.
        decode_ms: Time spent decoding, validating and committing it, ms.
    """

    frame: Frame
    slots: np.ndarray
    decode_ms: float


class VehicleState:
    """One vehicle's track history and its predictions, frame by frame.

    Args:
        predictor: The model (shared between vehicles; onnxruntime sessions are thread-safe).
        lane_map: The vehicle's lane map; ``None`` until :meth:`set_map` (no predictions meanwhile).
        config: History bounds and rules.

    Attributes:
        last_timing: Stage times of the latest :meth:`update` (accepted frames only).
        last_window_ms: The part of ``last_timing.preprocess_ms`` spent resampling the history
            onto the grid and assembling the window (the rest is ``Preprocessor.prepare``).
        last_inputs: Model inputs of the latest accepted frame (``None`` if it had no targets).
        restarts: How many times a backward time jump reset the history.
    """

    def __init__(
        self, predictor: Predictor, lane_map: pb.LaneMap | None = None, config: StateConfig | None = None
    ) -> None:
        self.predictor = predictor
        self.config = config if config is not None else StateConfig()
        pre = predictor.metadata.preprocess
        period_ns = pre.frame_period_ns
        window_ns = pre.window_frames * period_ns
        cfg = self.config
        self._history = TrackHistory(
            HistoryRules(
                window_frames=pre.window_frames,
                period_ns=period_ns,
                max_gap_ns=window_ns if cfg.max_gap_s is None else round(cfg.max_gap_s * 1e9),
                tolerance_ns=period_ns // 10 if cfg.edge_tolerance_s is None else round(cfg.edge_tolerance_s * 1e9),
                idle_ns=round(cfg.idle_timeout_s * 1e9),
                max_tracks=cfg.max_tracks,
                max_frames=cfg.max_buffered_frames,
            )
        )
        self._restart_ns = None if cfg.restart_after_backward_s is None else round(cfg.restart_after_backward_s * 1e9)
        self._preprocessor = None
        self._last_ns: int | None = None
        self.last_timing = StageTimes()
        self.last_window_ms = 0.0
        self.last_inputs: GraphInputs | None = None
        self.restarts = 0
        self._prepare_ms = 0.0
        self._inference_ms = 0.0
        if lane_map is not None:
            self.set_map(lane_map)

    # --- public API -------------------------------------------------------------------------

    def set_map(self, lane_map: pb.LaneMap) -> None:
        """Use ``lane_map`` from the next frame on (history is kept).

        Raises:
            GraphsimInputError: The map has no lanes (an empty payload decodes to an empty map,
                which must not replace a real one) or fails the preprocessing's validation.
        """
        from graphsim.runtime.preprocessing.preprocessor import Preprocessor

        if not lane_map.lanes:
            raise GraphsimInputError("the lane map has no lanes (field 'lanes')")
        self._preprocessor = Preprocessor(lane_map, self.predictor.metadata.preprocess)

    def use_preprocessor(self, preprocessor: Preprocessor) -> None:
        """Use a map already built for another state from the next frame on (a ``Preprocessor`` is
        immutable, so vehicles sharing one map share it instead of each building the lane index)."""
        if preprocessor.config != self.predictor.metadata.preprocess:
            raise GraphsimInputError("the preprocessor's config differs from the model's")
        self._preprocessor = preprocessor

    @property
    def preprocessor(self) -> Preprocessor | None:
        """The map's preprocessing (``None`` without a map)."""
        return self._preprocessor

    @property
    def has_map(self) -> bool:
        """Whether a lane map is set."""
        return self._preprocessor is not None

    @property
    def num_tracks(self) -> int:
        """Tracks currently held (ego included)."""
        return self._history.num_tracks

    @property
    def last_timestamp_ns(self) -> int | None:
        """Timestamp of the latest accepted frame."""
        return self._last_ns

    def reset(self) -> None:
        """Forget all history (the map is kept)."""
        self._history.clear()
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
        frame, slots = self._accept(msg)
        accepted = AcceptedFrame(frame, slots, (time.perf_counter() - start) * 1e3)
        inputs = self.prepare(accepted)
        return self.finish(accepted, inputs, self._predict(inputs), serialise=False)[0]

    def update_bytes(self, data: bytes) -> bytes:
        """:meth:`update` on a serialised ``TrackedObjects``; returns the serialised answer.

        Decode and encode timings then include the protobuf parse and serialisation.

        Raises:
            FrameRejectedError: As :meth:`update`; undecodable bytes are ``MALFORMED``.
        """
        accepted = self.accept_bytes(data)
        inputs = self.prepare(accepted)
        return self.finish(accepted, inputs, self._predict(inputs))[1]

    def accept_bytes(self, data: bytes) -> AcceptedFrame:
        """Decode, validate and commit a serialised frame to the history, without predicting.

        A frame that is not to be answered (a newer one of the vehicle waits) still goes
        through here: the windows of later frames need it.

        Raises:
            FrameRejectedError: As :meth:`update_bytes`; the state is then unchanged.
        """
        start = time.perf_counter()
        msg = pb.TrackedObjects()
        try:
            msg.ParseFromString(data)
        except DecodeError as exc:
            raise FrameRejectedError(
                f"tracks message of {len(data)} bytes does not decode: {exc}", DropReason.MALFORMED
            ) from exc
        frame, slots = self._accept(msg)
        return AcceptedFrame(frame, slots, (time.perf_counter() - start) * 1e3)

    def accept_fields(self, fields: FrameFields) -> AcceptedFrame:
        """:meth:`accept_bytes` of a frame another wire format's decoder already decoded (no
        protobuf in between): the same caps, checks and history, the same refusals.

        Raises:
            FrameRejectedError: As :meth:`update`; the state is then unchanged.
        """
        start = time.perf_counter()
        frame, slots = self._commit(fields)
        return AcceptedFrame(frame, slots, (time.perf_counter() - start) * 1e3)

    def prepare(self, accepted: AcceptedFrame) -> GraphInputs | None:
        """The model inputs of ``accepted``, which must be the latest frame committed.

        Returns:
            ``None`` without a map or without a target pedestrian.

        Raises:
            FrameRejectedError: The inputs are not finite (``MALFORMED``; the frame stays in
                the history, which only holds bounded, finite values).
        """
        start = time.perf_counter()
        inputs = None
        t_window = start
        if self._preprocessor is not None:
            window, targets = self._history.grid_window(accepted.frame, accepted.slots)
            t_window = time.perf_counter()
            if targets:
                inputs = self._preprocessor.prepare(window, targets=targets)
                try:
                    require_finite(inputs)
                except GraphsimInputError as exc:
                    raise FrameRejectedError(
                        f"frame {accepted.frame.timestamp_ns}: {exc}", DropReason.MALFORMED
                    ) from exc
        self._prepare_ms = (time.perf_counter() - start) * 1e3
        self.last_window_ms = (t_window - start) * 1e3
        return inputs

    def finish(
        self, accepted: AcceptedFrame, inputs: GraphInputs | None, probs: np.ndarray, serialise: bool = True
    ) -> tuple[pb.CrossingPredictions, bytes]:
        """The answer to ``accepted`` from the probabilities of its inputs (:meth:`prepare`).

        Args:
            accepted: The frame.
            inputs: Its inputs, ``None`` for an answer without pedestrians.
            probs: (P,) probabilities of ``inputs`` (empty for ``None``).
            serialise: Also return the serialised message (else ``b""``).
        """
        t_inf = time.perf_counter()
        self.last_inputs = inputs
        frame = accepted.frame
        out = pb.CrossingPredictions(timestamp_ns=frame.timestamp_ns, model_id=self.predictor.model_id)
        if inputs is not None:
            threshold = self.predictor.threshold
            for tid, p in zip(inputs.target_track_ids, probs.tolist(), strict=True):
                out.pedestrians.add(track_id=tid, probability=p, crossing=p >= threshold)
        data = out.SerializeToString(deterministic=True) if serialise else b""
        self.last_timing = StageTimes(
            decode_ms=accepted.decode_ms,
            preprocess_ms=self._prepare_ms,
            inference_ms=self._inference_ms,
            encode_ms=(time.perf_counter() - t_inf) * 1e3,
        )
        return out, data

    def record_inference_ms(self, inference_ms: float) -> None:
        """The inference time of the next :meth:`finish` (the share of a batched session run)."""
        self._inference_ms = inference_ms

    def _predict(self, inputs: GraphInputs | None) -> np.ndarray:
        start = time.perf_counter()
        # prepare() refused non-finite inputs already
        probs = self.predictor.predict_finite(inputs) if inputs is not None else np.zeros(0, dtype=np.float32)
        self._inference_ms = (time.perf_counter() - start) * 1e3
        return probs

    # --- internals --------------------------------------------------------------------------

    def _accept(self, msg: pb.TrackedObjects) -> tuple[Frame, np.ndarray]:
        """:meth:`_commit` of a protobuf frame."""
        self._check_cap(msg.timestamp_ns, len(msg.objects))  # before reading the objects' fields
        try:
            fields = fields_of_proto(msg)
        except GraphsimInputError as exc:
            raise FrameRejectedError(str(exc), DropReason.MALFORMED) from exc
        return self._commit(fields)

    def _check_cap(self, timestamp_ns: int, objects: int) -> None:
        cap = self.config.max_objects_per_frame
        if objects > cap:
            raise FrameRejectedError(
                f"frame {timestamp_ns}: {objects} objects exceed the cap of {cap} (field 'objects')",
                DropReason.OVERSIZED,
            )

    def _commit(self, fields: FrameFields) -> tuple[Frame, np.ndarray]:
        """Validate and order-check a frame, then commit it to the history.

        Returns:
            The frame and the history slot of each of its rows.
        """
        self._check_cap(fields.timestamp_ns, fields.num_objects)
        try:
            frame = validated_frame(fields)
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
        if self._history.ego_id is not None and self._history.ego_id != frame.track_ids[0]:
            # A new ego id is a new perception session: its tracks are unrelated to the old ones.
            self.reset()
            self.restarts += 1
        slots = self._history.commit(frame)
        self._last_ns = t
        return frame, slots


def predictions_by_track(msg: pb.CrossingPredictions) -> dict[str, float]:
    """``{track_id: probability}`` of a predictions message."""
    return {p.track_id: p.probability for p in msg.pedestrians}
