"""The multi-process compute tier of ``graphsim-stream`` (``StreamConfig.workers`` > 1).

One stream process on N cores: the parent keeps the zenoh session, subscribers, queryables and
publishers; N worker processes (multiprocessing *spawn*: a zenoh session and onnxruntime do not
survive a fork) each run a whole :class:`~graphsim.runtime.apps.stream_core.StreamCore` of their
own, with their own predictor (``intra_op_threads`` each), queues, admission, rounds, freshness
bound, newest-frame answering, batching and counters, exactly as the in-process tier.

Sharding: a vehicle belongs to one worker, chosen when it is first seen (the one with the fewest
active vehicles, ties in turn: :mod:`~graphsim.runtime.apps.stream_assignment`) and kept while the
worker holds it or a message of it is on the way (and for ``idle_eviction_s`` after, should it
come back), so its history, map and counters live in one worker and its answers keep their order (one pipe
each way per worker, one thread on each end; the parent's side is
:mod:`~graphsim.runtime.apps.stream_routing`, the worker's :mod:`~graphsim.runtime.apps.stream_worker`).
The parent hands over the raw payload bytes and their arrival instant (``CLOCK_MONOTONIC``, one
clock for every process on the host, so the freshness bound counts the hand-over too); a payload
over ``max_payload_bytes`` is never copied, only its drop is sent, so that the vehicle's own
status counts it.

Caps: ``max_vehicles``, ``max_new_vehicles``, ``queue_size`` and ``max_queued_bytes`` hold per
worker (a flood of one-message ids is spread over the workers like any newcomers). Messages waiting in the
parent for a worker (normally none: each worker's reader only queues them) are bounded by the same
``queue_size`` / ``max_queued_bytes``; beyond them they are dropped as ``queue_full``.

Status: ``<prefix>/status`` asks every worker for its counters and adds them up (latency
percentiles over the pooled samples); ``<prefix>/<vehicle>/status`` is answered by the workers
holding the vehicles asked for. ``workers``, ``worker_restarts``, ``workers_unavailable`` (those
that did not answer in time) and ``vehicles_per_worker`` (held by each; ``null`` where it did not
answer) are added.

Lifetime: every worker dies with the parent (``PR_SET_PDEATHSIG`` through
:func:`~graphsim.runtime.common.shutdown.die_with_parent`; the workers are started from one
supervisor thread that lives as long as the pool, since the signal follows the starting thread),
ignores SIGINT (the parent stops it) and exits at once on SIGTERM. A worker that dies is logged
as an error, counted (``worker_restarts``, an ``internal_error`` drop with the exit code in
``last_error``) and started again: its vehicles start over (history, counters; a map comes back
with ``--map``, the map query or the publisher's next map), since losing them silently forever is
the worse failure. What it had queued and not counted, and what the parent drops while no worker
takes it, is counted per vehicle (see :mod:`~graphsim.runtime.apps.stream_worker`, settling). A
worker that cannot start at all fails :meth:`WorkerPool.start` with its error.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import multiprocessing.connection
import os
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from graphsim.runtime.apps.stream_config import StreamConfig
from graphsim.runtime.apps.stream_queues import MessageKind
from graphsim.runtime.apps.stream_routing import WorkerRouter, WorkerSlot, widen_pipe
from graphsim.runtime.apps.stream_status import StatusParts
from graphsim.runtime.apps.stream_worker import WorkerSpec, worker_main
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.common.shutdown import stop_processes
from graphsim.runtime.inference.state import DropReason

log = logging.getLogger("graphsim.runtime.apps.stream")

STARTUP_TIMEOUT_S = 120.0  # spawn, imports and model load on a loaded 2-core machine take seconds
_RESTART_BACKOFF_S = 1.0  # between two starts of the same worker (a crash loop must not spin)
_STOP_GRACE_S = 3.0


class WorkerPool:
    """N worker processes behind one zenoh session (see the module docstring).

    Args:
        config: The stream's settings (``workers`` processes).
        model_path: The ONNX file every worker loads.
        default_map: The serialised default LaneMap, or ``None``.
        session: The parent's zenoh session: answers are published and maps queried on it.
        on_map_sample: Called with each map query reply sample (the server queues it as a map).
    """

    def __init__(
        self,
        config: StreamConfig,
        model_path: str,
        default_map: bytes | None,
        session: zenoh.Session,
        on_map_sample: Callable[[zenoh.Sample], None],
    ) -> None:
        self.config = config
        self._model_path = model_path
        self._default_map = default_map
        self._ctx = mp.get_context("spawn")
        self._stopping = threading.Event()
        self._router = WorkerRouter(config, session, on_map_sample, self._stopping)
        self._slots = self._router.slots
        self._started = threading.Event()
        self._start_error: str | None = None
        self._supervisor: threading.Thread | None = None
        self.restarts = 0  # guarded by the router's lock

    # --- lifecycle ------------------------------------------------------------------------------

    def start(self) -> None:
        """Start every worker and wait until all are ready.

        Raises:
            GraphsimInputError: A worker could not start (its error in the message).
        """
        self._router.start_senders()
        self._supervisor = threading.Thread(target=self._supervise, name="graphsim-stream-workers", daemon=True)
        self._supervisor.start()
        self._started.wait()
        if self._start_error is not None:
            self.stop()
            raise GraphsimInputError(self._start_error)

    def stop(self) -> None:
        """Stop every worker (their queued messages are discarded), promptly."""
        self._stopping.set()
        self._router.wake_senders()
        if self._supervisor is not None:
            self._supervisor.join(_STOP_GRACE_S + 5.0)
            self._supervisor = None
        self._router.join()

    def pids(self) -> list[int | None]:
        """The workers' current process ids (``None`` before the first start)."""
        with self._router.cond:
            return [None if s.process is None else s.process.pid for s in self._slots]

    def _supervise(self) -> None:
        """Start the workers, then restart any that dies until the pool stops (one thread: the
        parent-death signal of a process follows the thread that started it)."""
        for slot in self._slots:
            self._spawn(slot)
        for slot in self._slots:
            error = self._wait_ready(slot)
            if error is not None:
                self._start_error = f"graphsim-stream worker {slot.index} did not start: {error}"
                break
        self._started.set()
        if self._start_error is None:
            while not self._stopping.is_set():
                sentinels = [s.process.sentinel for s in self._slots]
                multiprocessing.connection.wait(sentinels, timeout=0.2)
                for slot in self._slots:
                    if not self._stopping.is_set() and slot.process.exitcode is not None:
                        self._restart(slot)
        self._shutdown_workers()

    def _spawn(self, slot: WorkerSlot) -> None:
        from_parent, to_worker = self._ctx.Pipe(duplex=False)
        from_worker, to_parent = self._ctx.Pipe(duplex=False)
        for conn in (to_worker, to_parent):
            widen_pipe(conn)
        spec = WorkerSpec(
            slot.index,
            self.config,
            self._model_path,
            self._default_map,
            os.getpid(),
            logging.getLogger().getEffectiveLevel(),
        )
        process = self._ctx.Process(
            target=worker_main,
            args=(spec, from_parent, to_parent),
            name=f"graphsim-stream-worker-{slot.index}",
            daemon=True,
        )
        slot.ready.clear()
        slot.failure = None
        process.start()
        from_parent.close()
        to_parent.close()
        self._router.attach(slot, process, to_worker, from_worker)

    def _wait_ready(self, slot: WorkerSlot) -> str | None:
        """``None`` once the worker is ready, else why it is not."""
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while not slot.ready.wait(0.1):
            if slot.process.exitcode is not None:
                slot.ready.wait(0.5)  # its failure message may still be in the pipe
                if slot.ready.is_set():
                    break
                return f"exited with code {slot.process.exitcode} before it was ready"
            if self._stopping.is_set():
                return "the stream is stopping"
            if time.monotonic() > deadline:
                return f"not ready after {STARTUP_TIMEOUT_S:.0f} s"
        if slot.failure is not None:
            return slot.failure
        self._router.wake_senders()  # its sender may deliver what waited
        return None

    def _restart(self, slot: WorkerSlot) -> None:
        """A worker died: say so loudly, count it, start it again (its vehicles start over)."""
        old = slot.process
        old.join(0.1)
        error = (
            f"worker {slot.index} (pid {old.pid}) exited with code {old.exitcode}; restarted, "
            f"its vehicles start over (history and counters)"
        )
        log.error("%s", error)
        with self._router.lock:
            self.restarts += 1
            self._router.totals.drop(DropReason.INTERNAL_ERROR, error)
        self._router.detach(slot)
        lost = self._router.count_lost(slot)
        if lost:
            log.error("worker %d died with %d messages it had not counted; counted as internal_error", slot.index, lost)
        while not self._stopping.is_set():
            self._spawn(slot)
            failure = self._wait_ready(slot)
            if failure is None:
                log.info("worker %d restarted (pid %d)", slot.index, slot.process.pid)
                return
            log.error("worker %d did not restart: %s; trying again", slot.index, failure)
            self._router.detach(slot)
            stop_processes([slot.process])
            self._router.count_lost(slot)  # what it was sent after its failure was reported
            self._stopping.wait(_RESTART_BACKOFF_S)

    def _shutdown_workers(self) -> None:
        """SIGTERM every worker (it exits at once: what it still holds is discarded), SIGKILL a late one."""
        stop_processes([s.process for s in self._slots if s.process is not None], grace_s=_STOP_GRACE_S)
        self._router.discard_pending()

    # --- messages and status (the router's) ---------------------------------------------------------

    def offer(self, kind: MessageKind, vehicle: str, payload: bytes, received_ns: int) -> None:
        """Hand a message to its vehicle's worker (from any transport thread; never blocks)."""
        self._router.offer(kind, vehicle, payload, received_ns)

    def count_drop(self, vehicle: str, kind: MessageKind | None, reason: DropReason, error: str) -> None:
        """A message of ``vehicle`` dropped in the parent: counted by its worker, in its status."""
        self._router.count_drop(vehicle, kind, reason, error)

    def status_parts(self) -> tuple[list[StatusParts], list[int | None]]:
        """Every answering worker's share of the status plus the parent's own; per worker the vehicles
        it holds (``None``: it did not answer)."""
        return self._router.status_parts()

    def worker_of(self, vehicle: str) -> int | None:
        """The worker ``vehicle`` belongs to (or last did); ``None`` for an id not seen or long forgotten."""
        return self._router.worker_of(vehicle)

    def vehicle_statuses(self, asked: str) -> list[tuple[str, dict[str, Any]]]:
        """``(key, status)`` of every held vehicle whose status key intersects ``asked``."""
        return self._router.vehicle_statuses(asked)

    def vehicle_status(self, vehicle: str) -> dict[str, Any] | None:
        """One vehicle's status from its worker, ``None`` if not held (or its worker did not answer)."""
        return self._router.vehicle_status(vehicle)
