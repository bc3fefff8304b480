"""``graphsim-stream``: crossing predictions over zenoh, live, one predictor state per vehicle.

The server takes ``<prefix>/*/tracks`` and ``<prefix>/*/map`` (key layout in
:mod:`graphsim.runtime.io.zenoh_keys`) and answers every tracks frame it accepts with one
``CrossingPredictions`` on ``<prefix>/<vehicle>/crossing``, stamped with the frame's time.

This module owns the transport: :class:`StreamServer` (zenoh session, subscribers, status
queryables) and :func:`serve`. The rest is beside it: settings in
:mod:`~graphsim.runtime.apps.stream_config`, admission, rounds and answers in
:mod:`~graphsim.runtime.apps.stream_core`, the per-vehicle queues in
:mod:`~graphsim.runtime.apps.stream_queues`, counters and status lines in
:mod:`~graphsim.runtime.apps.stream_status`.

Threading: zenoh delivers samples on its own threads. One subscriber on ``<prefix>/*/*``
takes both tracks and maps: zenoh-python runs each subscriber's callback on its own thread,
so with two subscribers a vehicle's map could overtake, or fall behind, the frames published
after it; one subscriber keeps each link's order. The callback only checks the payload size
and hands the raw bytes to :meth:`StreamServer.offer` (the transport-agnostic entry of the
core), which puts them on the vehicle's own queue (:mod:`graphsim.runtime.apps.stream_queues`).
A worker thread serves rounds: every vehicle with something waiting, in turn. Each
vehicle's maps and frames are applied in arrival order, every accepted frame feeds its
history, and only its newest is answered (older ones count as ``stale``), unless it is older
than ``max_answer_age_ms`` (``expired``). So inference never blocks zenoh, per-vehicle order
is kept, one vehicle's burst costs the others at most one round, and a worker that falls
behind answers fresh frames and counts the rest instead of building a queue seconds deep.
With ``workers`` = 1 (the default) that thread is in this process; with ``workers`` = N > 1 the
server keeps only the transport and N worker processes run the rounds, each for the vehicles
assigned to it when first seen, balanced over the workers (:mod:`graphsim.runtime.apps.stream_workers`).

Admission: an id that sent one message is *new* and competes only with other new ids for
``max_new_vehicles`` places (and a few queue places and turns per round); an id seen twice is
established (up to ``max_vehicles``), so a flood of one-message ids cannot lock real vehicles out.

Bad input never stops the process: every refused message is counted under a
:class:`DropReason` (per vehicle and process-wide, readable from the status queryables) and
the last error text is kept. Memory is bounded: payload bytes, queue length, objects per
frame, tracks per vehicle and vehicles are capped, and a vehicle silent for
``idle_eviction_s`` is forgotten (its state, map and counters; process totals keep them).

Frames that arrive before any map is known (no ``--map``, no ``<prefix>/<vehicle>/map`` yet)
are accepted and answered with an empty prediction: the vehicle's history builds up so that
predictions start with the first frame after the map arrives. They are counted as
``frames_without_map``, and meanwhile the server asks ``<prefix>/<vehicle>/map`` for the map
with a zenoh query, since a map published once before this process started is gone. A map
message identical to the held one is ignored (publishers may repeat it); a different one
replaces it from the next frame on, keeping the track history, at most once per
``min_map_interval_s`` (a newer map waits for its turn, superseding any waiting one).
"""

from __future__ import annotations

import gc
import json
import logging
import threading
import time
from typing import Any

import zenoh

from graphsim.runtime.apps.stream_core import StreamCore
from graphsim.runtime.apps.stream_queues import MessageKind
from graphsim.runtime.apps.stream_status import process_status, status_line
from graphsim.runtime.apps.stream_workers import WorkerPool
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.inference.state import DropReason
from graphsim.runtime.io.zenoh_keys import (
    DEFAULT_STREAM_ENDPOINT,
    MAP,
    STATUS,
    TRACKS,
    open_session,
    vehicle_of,
)

log = logging.getLogger(__name__)


class StreamServer(StreamCore):
    """The zenoh subscriber / publisher around per-vehicle :class:`VehicleState`.

    Use :meth:`start` / :meth:`stop` or the context manager; :func:`serve` runs one until a
    stop event (the CLI sets it on SIGINT / SIGTERM).

    Args:
        config: Stream settings.
        predictor: The model, shared by all vehicles.
        default_map: Lane map for vehicles that have not published one (``--map``).
        adapter: Speaks another key layout and payload encoding instead of graphsim's (e.g.
            :class:`~graphsim.runtime.ros2.rmw_zenoh.Ros2StreamAdapter`): its keys are subscribed,
            each routed to a leaf and vehicle, its publishers answer, its decoders turn payloads
            into frames. Queues, caps, counters and status stay the same.
    """

    _pool: WorkerPool | None = None  # the worker processes, with ``workers`` > 1 while started

    # --- lifecycle ----------------------------------------------------------------------------

    def start(self) -> None:
        """Open the zenoh session, declare subscribers and queryables, start the worker.

        Raises:
            GraphsimInputError: The zenoh session cannot be opened.
        """
        if self._session is not None:
            return
        prefix = self.config.prefix
        self._session = open_session(self.config.zenoh, default_listen=(DEFAULT_STREAM_ENDPOINT,))
        self._started_s = time.monotonic()
        self._stop.clear()
        if self.config.workers > 1:
            self._pool = WorkerPool(
                self.config,
                str(self.predictor.model_path),
                self._default_map_bytes,
                self._session,
                lambda sample: self._on_sample(sample, MAP),
            )
            try:
                self._pool.start()
            except GraphsimInputError:
                self._pool = None
                self._session.close()
                self._session = None
                raise
        else:
            self._worker = threading.Thread(target=self._work, name="graphsim-stream-worker", daemon=True)
            self._worker.start()
        s = self._session
        if self.adapter is None:
            # REMOTE: this session's own crossing publications must not come back to it.
            self._declared = [
                s.declare_subscriber(f"{prefix}/*/*", self._on_input, allowed_origin=zenoh.Locality.REMOTE)
            ]
        else:  # the adapter's keys replace graphsim's inputs (its vehicles answer in its encoding)
            self._declared = []
            for key in self.adapter.subscriptions():
                self._declared.append(
                    s.declare_subscriber(key, self._on_adapter_input, allowed_origin=zenoh.Locality.REMOTE)
                )
            self._declared += self.adapter.declare_extras(s)
        self._declared += [
            s.declare_queryable(f"{prefix}/{STATUS}", self._on_process_status),
            s.declare_queryable(f"{prefix}/*/{STATUS}", self._on_vehicle_status),
        ]
        keys = self.adapter.subscriptions() if self.adapter is not None else [f"{prefix}/*/{TRACKS}"]
        log.info(
            "graphsim-stream listening on %s (model %s, %d worker%s)",
            ", ".join(keys),
            self.predictor.model_id,
            self.config.workers,
            "" if self.config.workers == 1 else "s",
        )

    def stop(self, timeout_s: float = 5.0) -> None:
        """Undeclare everything, stop the worker (messages still queued are discarded), close."""
        if self._session is None:
            return
        for entity in self._declared:
            entity.undeclare()
        self._declared = []
        self._stop.set()
        if self._worker is not None:
            self._worker.join(timeout_s)
            self._worker = None
        if self._pool is not None:
            self._pool.stop()
            self._pool = None
        if self._queues.depth:
            log.info("shutting down with %d queued messages unanswered", self._queues.depth)
        with self._lock:
            for v in self._vehicles.values():
                v.publisher.undeclare()
            self._vehicles.clear()
        self._session.close()
        self._session = None

    def __enter__(self) -> StreamServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- with worker processes: hand over, ask them -------------------------------------------

    def offer(self, kind: MessageKind, vehicle: str, payload: Any, received_ns: int) -> None:
        """Queue one message (see :meth:`StreamCore.offer`); with worker processes, hand it to its vehicle's."""
        pool = self._pool
        if pool is None:
            super().offer(kind, vehicle, payload, received_ns)
            return
        too_large = self.too_large(kind.value, payload)
        if too_large is not None:
            pool.count_drop(vehicle, kind, DropReason.PAYLOAD_TOO_LARGE, too_large)
            return
        pool.offer(kind, vehicle, payload if isinstance(payload, bytes) else payload.to_bytes(), received_ns)

    def status(self) -> dict[str, Any]:
        """Process-wide status; with worker processes the sum of theirs (:mod:`.stream_workers`)."""
        pool = self._pool
        if pool is None:
            return super().status()
        parts, held = pool.status_parts()
        return process_status(
            parts,
            self.config.latency_samples,
            **self._status_fields(),
            workers=self.config.workers,
            worker_restarts=pool.restarts,
            workers_unavailable=sum(n is None for n in held),
            vehicles_per_worker=held,
        )

    def vehicle_status(self, vehicle: str) -> dict[str, Any] | None:
        """One vehicle's status, ``None`` if not held."""
        pool = self._pool
        return super().vehicle_status(vehicle) if pool is None else pool.vehicle_status(vehicle)

    def vehicle_statuses(self, asked: str) -> list[tuple[str, dict[str, Any]]]:
        """``(status key, status)`` of every held vehicle whose status key intersects ``asked``."""
        pool = self._pool
        return super().vehicle_statuses(asked) if pool is None else pool.vehicle_statuses(asked)

    def worker_of(self, vehicle: str) -> int | None:
        """The index of the worker process ``vehicle`` belongs to (``None``: one process, or not seen)."""
        pool = self._pool
        return None if pool is None else pool.worker_of(vehicle)

    def worker_pids(self) -> list[int | None]:
        """The worker processes' ids (empty with ``workers`` = 1: no other process)."""
        pool = self._pool
        return [] if pool is None else pool.pids()

    # --- status queryables ---------------------------------------------------------------------

    def _on_process_status(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, json.dumps(self.status()))

    def _on_vehicle_status(self, query: zenoh.Query) -> None:
        asked = str(query.key_expr)
        answers = self.vehicle_statuses(asked)
        for key, status in answers:
            query.reply(key, json.dumps(status))
        if not answers and "*" not in asked:
            query.reply_err(json.dumps({"error": f"vehicle not held: {asked}"}))

    # --- zenoh callbacks (zenoh threads: no decoding, no inference) --------------------------

    def _on_input(self, sample: zenoh.Sample) -> None:
        """Every sample under ``<prefix>/*/*``: tracks and maps go on, anything else is not ours."""
        leaf = str(sample.key_expr).rsplit("/", 1)[-1]
        if leaf in (TRACKS, MAP):
            self._on_sample(sample, leaf)

    def _on_adapter_input(self, sample: zenoh.Sample) -> None:
        """A sample on one of the adapter's keys: routed by the adapter to a leaf and vehicle.

        Tracks and maps are queued as usual. A side input (the ROS 2 ego) is handed to the adapter
        at once on this zenoh thread: it arrives on another subscriber than the frames it must
        precede, and queueing it could put it behind them.
        """
        route = self.adapter.route(str(sample.key_expr))
        if route is None:
            return
        leaf, vehicle = route
        if leaf in (TRACKS, MAP):
            self._on_sample(sample, leaf, vehicle)
            return
        too_large = self.too_large(leaf, sample.payload)
        if too_large is not None:
            self._count_early_drop(vehicle, None, DropReason.PAYLOAD_TOO_LARGE, too_large)
            return
        try:
            self.adapter.side_input(leaf, sample.payload.to_bytes())
        except GraphsimInputError as exc:
            self._count_early_drop(vehicle, None, DropReason.MALFORMED, f"vehicle '{vehicle}' {leaf}: {exc}")

    def _on_sample(self, sample: zenoh.Sample, leaf: str, vehicle: str | None = None) -> None:
        received_ns = time.monotonic_ns()
        if vehicle is None:
            vehicle = vehicle_of(self.config.prefix, str(sample.key_expr), leaf)
        if vehicle is None:  # the subscription's wildcard guarantees the form; defensive only
            return
        self.offer(MessageKind(leaf), vehicle, sample.payload, received_ns)


def serve(server: StreamServer, stop: threading.Event, status_every_s: float = 0.0) -> None:
    """Run ``server`` until ``stop`` is set, logging a status line every ``status_every_s`` (0: never).

    After start-up the process's objects so far (modules, model, zenoh session) are frozen out of
    the garbage collector: they live as long as the process, and a full collection that scanned
    them would stall the frame it hits (7.9 ms measured for the ~32 000 start-up objects, against
    < 0.01 ms once frozen).
    """
    server.start()
    gc.collect()
    gc.freeze()
    try:
        while not stop.wait(status_every_s if status_every_s > 0 else 0.5):
            if status_every_s > 0:
                log.info("%s", status_line(server.status()))
    finally:
        server.stop()
