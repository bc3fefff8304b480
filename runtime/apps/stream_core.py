"""The core of ``graphsim-stream``, behind any transport: admission, the worker's rounds (maps and
frames in arrival order, the newest fresh frame answered), where a frame enters a vehicle's state
(protobuf bytes, or an adapter's already decoded fields) and the status counters. The per-vehicle
records are in :mod:`~graphsim.runtime.apps.stream_vehicles`, the maps' turns and queries in
:mod:`~graphsim.runtime.apps.stream_maps`. :class:`~graphsim.runtime.apps.stream.StreamServer` adds
the zenoh session, subscribers and queryables; its module docstring describes threading, admission
and caps.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from typing import Any

import numpy as np
import zenoh

from graphsim.runtime.apps.stream_config import AnswerPolicy, StreamConfig
from graphsim.runtime.apps.stream_maps import StreamMaps
from graphsim.runtime.apps.stream_queues import MessageKind, PutResult, QueuedMessage, VehicleQueues
from graphsim.runtime.apps.stream_status import Counters, StatusParts, process_status
from graphsim.runtime.apps.stream_vehicles import Job, Sighting, VehicleRecord
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.inference.batching import predict_together
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.inference.state import AcceptedFrame, DropReason, FrameRejectedError, VehicleState
from graphsim.runtime.io.zenoh_keys import (
    CROSSING,
    MAP,
    STATUS,
    ServerTiming,
    declare_publisher,
    vehicle_key,
)
from graphsim.runtime.proto import pb

log = logging.getLogger("graphsim.runtime.apps.stream")  # the server's one logger, whichever module logs

# Vehicle ids whose messages are counted (least recently seen forgotten first): an id seen twice is
# established, even if it was forgotten or refused in between, which one-message flood ids never are.
_REMEMBERED_IDS = 4096
# New vehicles (one message so far) served per round: the work a flood of fresh ids adds to a round.
_NEW_VEHICLES_PER_ROUND = 2


class StreamCore:
    """Admission, rounds, maps and answers of the stream (see :class:`~graphsim.runtime.apps.stream.StreamServer`,
    which adds the transport and takes the same arguments)."""

    def __init__(
        self,
        config: StreamConfig,
        predictor: Predictor,
        default_map: pb.LaneMap | None = None,
        adapter: Any = None,
    ) -> None:
        if adapter is not None and config.workers > 1:
            # The adapter's ego side input and per-vehicle decoders live in this process.
            raise GraphsimInputError(
                f"workers {config.workers} with the ROS 2 adapter: only workers 1 is supported with --ros2"
            )
        self.config = config
        self.adapter = adapter
        self.predictor = predictor
        self.default_map = default_map
        self._default_map_bytes = None if default_map is None else default_map.SerializeToString(deterministic=True)
        # Built once: every vehicle without a map of its own shares it.
        self._default_preprocessor = None if default_map is None else VehicleState(predictor, default_map).preprocessor
        self._state_config = config.state
        self._queues = VehicleQueues(
            config.queue_size,
            config.max_queued_bytes,
            config.max_waiting_frames,
            max_new_messages=config.max_new_vehicles,
            new_per_round=_NEW_VEHICLES_PER_ROUND,
            new_per_s=config.new_vehicles_per_s,
        )
        self._lock = threading.Lock()  # guards counters and the vehicle table
        self._vehicles: dict[str, VehicleRecord] = {}
        self._sightings: OrderedDict[str, Sighting] = OrderedDict()  # guarded by _lock
        self._totals = Counters(config.latency_samples)
        self._evicted = 0
        self._evicted_new = 0
        self.maps = StreamMaps(config, self._lock, self._totals, self._vehicles, self._count, self._request_map)
        self._retired: list[VehicleRecord] = []  # forgotten in this round; publishers undeclared after it
        self._stop = threading.Event()
        self._worker: threading.Thread | None = None
        self._session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self._started_s = time.monotonic()

    # --- status -------------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """Process-wide status (what ``<prefix>/status`` replies, as a dict)."""
        parts = self.status_parts()
        return process_status(
            [parts],
            self.config.latency_samples,
            **self._status_fields(),
            workers=1,
            worker_restarts=0,
            workers_unavailable=0,
            vehicles_per_worker=[len(parts.vehicle_ids)],
        )

    def _status_fields(self) -> dict[str, Any]:
        """The process status's fields that do not come from the compute tiers."""
        return {
            "prefix": self.config.prefix,
            "model_id": self.predictor.model_id,
            "uptime_s": time.monotonic() - self._started_s,
            "queue_size": self.config.queue_size * self.config.workers,
        }

    def status_parts(self) -> StatusParts:
        """This core's share of the process status (a snapshot)."""
        with self._lock:
            return StatusParts(
                totals=self._totals.copy(),
                vehicle_ids=tuple(sorted(self._vehicles)),
                new_vehicles=sum(not v.established for v in self._vehicles.values()),
                tracks=sum(v.state.num_tracks for v in self._vehicles.values()),
                evicted_vehicles=self._evicted,
                evicted_new_vehicles=self._evicted_new,
                queue_depth=self._queues.depth,
                queued_bytes=self._queues.queued_bytes,
            )

    def vehicle_status(self, vehicle: str) -> dict[str, Any] | None:
        """One vehicle's status (what ``<prefix>/<vehicle>/status`` replies), ``None`` if not held."""
        with self._lock:
            v = self._vehicles.get(vehicle)
            if v is None:
                return None
            out = v.counters.to_dict()
            out.update(
                vehicle=vehicle,
                tracks=v.state.num_tracks,
                has_map=v.state.has_map,
                map_waiting=v.waiting_map is not None,
                last_timestamp_ns=v.state.last_timestamp_ns,
                idle_s=time.monotonic() - v.last_seen_s,
                established=v.established,
                evicted_while_new=v.evicted_while_new,
            )
        return out

    def vehicle_statuses(self, asked: str) -> list[tuple[str, dict[str, Any]]]:
        """``(status key, status)`` of every held vehicle whose status key intersects the key expression ``asked``."""
        ask = zenoh.KeyExpr(asked)
        with self._lock:
            names = sorted(self._vehicles)
        out = []
        for name in names:
            key = vehicle_key(self.config.prefix, name, STATUS)
            if ask.intersects(zenoh.KeyExpr(key)):
                status = self.vehicle_status(name)
                if status is not None:
                    out.append((key, status))
        return out

    def offer(self, kind: MessageKind, vehicle: str, payload: Any, received_ns: int) -> None:
        """Queue one message from any transport thread (zenoh here; the one entry of the core).

        Args:
            kind: Tracks frame or lane map.
            vehicle: The vehicle id.
            payload: The raw protobuf bytes (``bytes`` or anything with ``len()`` and ``to_bytes()``,
                which is called only when the size is within ``max_payload_bytes``).
            received_ns: ``time.monotonic_ns()`` at arrival.
        """
        too_large = self.too_large(kind.value, payload)
        if too_large is not None:
            self._count_early_drop(vehicle, kind, DropReason.PAYLOAD_TOO_LARGE, too_large)
            return
        data = payload if isinstance(payload, bytes) else payload.to_bytes()
        with self._lock:
            sighting = self._sightings.get(vehicle)
            if sighting is None:
                sighting = self._sightings[vehicle] = Sighting()
                if len(self._sightings) > _REMEMBERED_IDS:
                    self._sightings.popitem(last=False)
            else:
                self._sightings.move_to_end(vehicle)
            sighting.messages += 1
            known = sighting.messages >= 2
        result, shed = self._queues.put(QueuedMessage(kind, vehicle, data, received_ns), known=known)
        if result is PutResult.FULL:
            with self._lock:
                if vehicle not in self._vehicles:
                    sighting.refused += 1
            self._count_early_drop(vehicle, kind, DropReason.QUEUE_FULL, "worker queue full")
        elif shed is not None:
            with self._lock:
                if vehicle not in self._vehicles:
                    sighting.shed += 1
            self._count_early_drop(
                vehicle,
                MessageKind.TRACKS,
                DropReason.SHED,
                f"more than max_waiting_frames {self.config.max_waiting_frames} frames waited; the oldest was dropped",
            )

    def too_large(self, what: str, payload: Any) -> str | None:
        """The error of a payload over ``max_payload_bytes`` (``what`` names it), ``None`` within it."""
        size = len(payload)
        if size <= self.config.max_payload_bytes:
            return None
        return f"{what} payload of {size} bytes exceeds max_payload_bytes {self.config.max_payload_bytes}"

    def _count_early_drop(self, vehicle: str, kind: MessageKind | None, reason: DropReason, error: str) -> None:
        """Count a message dropped before it was queued (``kind`` None: a side input, no frame or map)."""
        with self._lock:
            targets = [self._totals]
            v = self._vehicles.get(vehicle)
            if v is not None:
                targets.append(v.counters)
            for c in targets:
                if kind is MessageKind.TRACKS:
                    c.frames_received += 1
                elif kind is MessageKind.MAP:
                    c.maps_received += 1
                c.drop(reason, error)

    # --- worker -------------------------------------------------------------------------------

    def _work(self) -> None:
        """The worker thread: rounds until the stop event."""
        next_eviction_s = time.monotonic() + 0.5
        while not self._stop.is_set():
            next_eviction_s = self._work_once(0.1, next_eviction_s)

    def _work_once(self, timeout_s: float, next_eviction_s: float) -> float:
        """One round (waiting up to ``timeout_s`` for a message), waiting maps, idle eviction when
        due; the next eviction instant."""
        every = self.config.answer_policy is AnswerPolicy.EVERY
        served = self._queues.take_round(timeout_s, max_frames_per_vehicle=1 if every else None)
        if served:
            try:
                self._serve_round(served)
            except Exception as exc:  # never let one round stop the stream
                log.exception("unexpected error in a round of %d vehicles", len(served))
                with self._lock:
                    self._totals.drop(DropReason.INTERNAL_ERROR, f"{type(exc).__name__}: {exc}")
        now_s = time.monotonic()
        self.maps.apply_all_waiting(now_s)
        if now_s >= next_eviction_s:
            self._evict_idle(now_s)
            next_eviction_s = now_s + 0.5
        return next_eviction_s

    def _serve_round(self, served: list[tuple[str, list[QueuedMessage]]]) -> None:
        """Absorb every served vehicle's messages, then answer each one's newest fresh frame."""
        # (wall, thread CPU) at dequeue, only for the timing attachment
        dequeued = (time.monotonic_ns(), time.thread_time_ns()) if self.config.timing_attachment else None
        jobs = []
        for name, messages in served:
            v = self._admit(name, len(messages))
            try:
                job = self._absorb(v, messages)
            except Exception as exc:  # one vehicle's failure must not cost the others their answers
                log.exception("unexpected error on vehicle '%s'", name)
                self._count(v, DropReason.INTERNAL_ERROR, f"{type(exc).__name__}: {exc}")
                continue
            if job is not None:
                jobs.append(job)
        try:
            self._answer(jobs, dequeued)
        finally:
            with self._lock:
                retired, self._retired = self._retired, []
            for v in retired:
                v.publisher.undeclare()

    def _admit(self, name: str, messages: int) -> VehicleRecord:
        """The vehicle's entry, created on first use; a newcomer may take a new vehicle's place."""
        now_s = time.monotonic()
        with self._lock:
            v = self._vehicles.get(name)
            if v is not None:
                v.last_seen_s = now_s
                v.messages_seen += messages
                return v
            sighting = self._sightings.get(name) or Sighting(messages=messages)
            established = sum(u.established for u in self._vehicles.values())
            if sighting.messages < 2 or established >= self.config.max_vehicles:
                new = [u for u in self._vehicles.values() if not u.established]
                if len(new) >= self.config.max_new_vehicles:
                    self._forget_new(min(new, key=lambda u: u.last_seen_s))
        # Building the state (map validation) and declaring the publisher happen unlocked.
        state = VehicleState(self.predictor, None, self._state_config)
        if self._default_preprocessor is not None:
            state.use_preprocessor(self._default_preprocessor)
        publisher = self._declare_vehicle_publisher(name)
        decoder = None if self.adapter is None else self.adapter.vehicle_decoder()
        v = VehicleRecord(name, state, publisher, self.config.latency_samples, now_s, decoder)
        v.map_bytes = self._default_map_bytes
        v.messages_seen = max(sighting.messages, messages)
        v.evicted_while_new = sighting.evicted_while_new
        with self._lock:  # what was dropped before it was held is its own, up to this instant
            for reason, n in ((DropReason.QUEUE_FULL, sighting.refused), (DropReason.SHED, sighting.shed)):
                if n:
                    v.counters.dropped[reason] = n
            sighting.refused = sighting.shed = 0
            self._vehicles[name] = v
        return v

    def _declare_vehicle_publisher(self, name: str) -> Any:
        """Where the vehicle's answers go (``put(payload, attachment=...)``, ``undeclare()``)."""
        if self.adapter is not None:
            return self.adapter.declare_publisher(self._session, name)
        return declare_publisher(self._session, vehicle_key(self.config.prefix, name, CROSSING))

    def _request_map(self, vehicle: str) -> None:
        """Send the map query of ``vehicle`` (the transport's; a worker process asks its parent)."""
        self._session.get(
            vehicle_key(self.config.prefix, vehicle, MAP),
            lambda reply: None if reply.ok is None else self._on_sample(reply.ok, MAP),
            timeout=self.config.map_query_interval_s,
        )

    def _count(self, v: VehicleRecord, reason: DropReason, error: str) -> None:
        """Count one dropped message of ``v`` (process totals and its own counters)."""
        with self._lock:
            for c in (self._totals, v.counters):
                c.drop(reason, error)

    def _forget_new(self, v: VehicleRecord) -> None:
        """Forget a vehicle that sent one message (called with the lock held)."""
        del self._vehicles[v.name]
        sighting = self._sightings.get(v.name)
        if sighting is not None:
            sighting.evicted_while_new += 1
        self._evicted_new += 1
        self._retired.append(v)  # its answer of this round may still be published

    def _absorb(self, v: VehicleRecord, messages: list[QueuedMessage]) -> Job | None:
        """Apply a vehicle's maps and feed its frames in arrival order; the job of its newest accepted frame.

        Every accepted frame goes into the history (the windows of later frames need it); only the
        newest is answered, and only if it waited at most ``max_answer_age_ms``.
        """
        job = None
        for m in messages:
            if m.kind is MessageKind.MAP:
                self.maps.take(v, m)
                continue
            with self._lock:
                for c in (self._totals, v.counters):
                    c.frames_received += 1
            self.maps.apply_waiting(v, time.monotonic())
            restarts_before = v.state.restarts if job is None else job.restarts_before
            try:
                accepted = self._accept_frame(v, m.payload)
            except FrameRejectedError as exc:
                self._count(v, exc.reason, f"vehicle '{v.name}': {exc}")
                continue
            if job is not None:  # a newer frame of the vehicle was accepted: the older one is not answered
                self._count_skipped(v, stale=True)
            job = Job(v, m, accepted, restarts_before)
        if job is not None and (time.monotonic_ns() - job.message.received_ns) / 1e6 > self.config.max_answer_age_ms:
            self._count_skipped(v, stale=False)
            self._add_restarts(v, job.restarts_before)
            return None
        return job

    @staticmethod
    def _accept_frame(v: VehicleRecord, payload: bytes) -> AcceptedFrame:
        """Where a frame enters the vehicle's state: ``graphsim.v1`` protobuf bytes are parsed, an
        adapter's frame comes from its decoder already decoded (no protobuf in between).

        Raises:
            FrameRejectedError: The frame is refused (counted by the caller under its reason).
        """
        if v.decoder is None:
            return v.state.accept_bytes(payload)
        return v.state.accept_fields(v.decoder.decode(payload))

    def _count_skipped(self, v: VehicleRecord, *, stale: bool) -> None:
        with self._lock:
            for c in (self._totals, v.counters):
                if stale:
                    c.stale += 1
                else:
                    c.expired += 1

    def _add_restarts(self, v: VehicleRecord, restarts_before: int) -> None:
        with self._lock:
            for c in (self._totals, v.counters):
                c.restarts += v.state.restarts - restarts_before

    def _answer(self, jobs: list[Job], dequeued: tuple[int, int] | None) -> None:
        """Preprocess every job, run inference (one call for all with ``batch_inference``), publish."""
        ready = []
        for job in jobs:
            try:
                job.inputs = job.vehicle.state.prepare(job.accepted)
            except FrameRejectedError as exc:
                self._count(job.vehicle, exc.reason, f"vehicle '{job.vehicle.name}': {exc}")
                self._add_restarts(job.vehicle, job.restarts_before)
                continue
            ready.append(job)
        if self.config.batch_inference:
            start = time.perf_counter()
            all_probs = predict_together(self.predictor, [job.inputs for job in ready])
            inference_ms = (time.perf_counter() - start) * 1e3
            for job, probs in zip(ready, all_probs, strict=True):
                job.vehicle.state.record_inference_ms(inference_ms)
                self._publish(job, probs, dequeued)
        else:
            for job in ready:
                start = time.perf_counter()
                probs = predict_together(self.predictor, [job.inputs])[0]
                job.vehicle.state.record_inference_ms((time.perf_counter() - start) * 1e3)
                self._publish(job, probs, dequeued)

    def _publish(self, job: Job, probs: np.ndarray, dequeued: tuple[int, int] | None) -> None:
        v, item = job.vehicle, job.message
        if v.decoder is None:
            _, answer = v.state.finish(job.accepted, job.inputs, probs)
        else:  # the adapter encodes the message itself: no protobuf bytes in between
            message, _ = v.state.finish(job.accepted, job.inputs, probs, serialise=False)
            answer = v.decoder.encode(v.state, message)
        if (time.monotonic_ns() - item.received_ns) / 1e6 > self.config.max_answer_age_ms:
            # Computing it took the frame past the bound: still no answer that late.
            self._count_skipped(v, stale=False)
            self._add_restarts(v, job.restarts_before)
            return
        if dequeued is not None:
            dequeued_ns, dequeued_cpu_ns = dequeued
            computed_ns = time.monotonic_ns()
            compute_cpu_ms = (time.thread_time_ns() - dequeued_cpu_ns) / 1e6
            t = v.state.last_timing
            timing = ServerTiming(
                item.received_ns,
                dequeued_ns,
                computed_ns,
                time.monotonic_ns(),
                t.decode_ms,
                t.preprocess_ms,
                t.inference_ms,
                t.encode_ms,
                compute_cpu_ms,
            )
            v.publisher.put(answer, attachment=timing.to_bytes())
        else:
            v.publisher.put(answer)
        latency_ms = (time.monotonic_ns() - item.received_ns) / 1e6
        if not v.state.has_map:
            self.maps.ask_for(v)
        with self._lock:
            for c in (self._totals, v.counters):
                c.record(latency_ms, v.state.last_timing)
                c.restarts += v.state.restarts - job.restarts_before
                if not v.state.has_map:
                    c.frames_without_map += 1

    def _evict_idle(self, now_s: float) -> None:
        with self._lock:
            idle = [
                name
                for name, v in self._vehicles.items()
                if now_s - v.last_seen_s
                > (self.config.idle_eviction_s if v.established else self.config.new_vehicle_idle_s)
            ]
            gone = [self._vehicles.pop(name) for name in idle]
            self._evicted += len(gone)
        for v in gone:
            v.publisher.undeclare()
            log.info("evicted idle vehicle '%s'", v.name)
