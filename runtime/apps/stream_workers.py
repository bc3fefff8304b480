"""The multi-process compute tier of ``graphsim-stream`` (``StreamConfig.workers`` > 1).

One stream process on N cores: the parent keeps the zenoh session, subscribers, queryables and
publishers; N worker processes (multiprocessing *spawn*: a zenoh session and onnxruntime do not
survive a fork) each run a whole :class:`~graphsim.runtime.apps.stream_core.StreamCore` of their
own, with their own predictor (``intra_op_threads`` each), queues, admission, rounds, freshness
bound, newest-frame answering, batching and counters, exactly as the in-process tier.

Sharding: a vehicle belongs to worker ``crc32(id) % N`` (:func:`worker_of`, stable across
processes and runs), so its history, map and counters live in one worker and its answers keep
their order (one pipe each way per worker, one thread on each end). The parent hands over the raw
payload bytes and their arrival instant (``CLOCK_MONOTONIC``, one clock for every process on the
host, so the freshness bound counts the hand-over too); a payload over ``max_payload_bytes`` is
never copied, only its drop is sent, so that the vehicle's own status counts it.

Caps: ``max_vehicles``, ``max_new_vehicles``, ``queue_size`` and ``max_queued_bytes`` hold per
worker (a flood of ids is spread over the workers by the same hash). Messages waiting in the
parent for a worker (normally none: each worker's reader only queues them) are bounded by the same
``queue_size`` / ``max_queued_bytes``; beyond them they are dropped as ``queue_full``.

Status: ``<prefix>/status`` asks every worker for its counters and adds them up (latency
percentiles over the pooled samples); ``<prefix>/<vehicle>/status`` is answered by the workers
holding the vehicles asked for. ``workers``, ``worker_restarts`` and ``workers_unavailable`` (those
that did not answer in time) are added.

Lifetime: every worker dies with the parent (``PR_SET_PDEATHSIG`` through
:func:`~graphsim.runtime.common.shutdown.die_with_parent`; the workers are started from one
supervisor thread that lives as long as the pool, since the signal follows the starting thread),
ignores SIGINT (the parent stops it) and exits at once on SIGTERM. A worker that dies is logged
as an error, counted (``worker_restarts``, an ``internal_error`` drop with the exit code in
``last_error``) and started again: its vehicles start over (history, counters; a map comes back
with ``--map``, the map query or the publisher's next map), since losing them silently forever is
the worse failure. A worker that cannot start at all fails :meth:`WorkerPool.start` with its error.
"""

from __future__ import annotations

import contextlib
import fcntl
import gc
import itertools
import logging
import multiprocessing as mp
import multiprocessing.connection
import os
import threading
import time
import zlib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from graphsim.runtime.apps.stream_config import StreamConfig
from graphsim.runtime.apps.stream_core import StreamCore
from graphsim.runtime.apps.stream_queues import MessageKind
from graphsim.runtime.apps.stream_status import Counters, StatusParts
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.common.shutdown import die_with_parent, stop_processes
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.inference.state import DropReason
from graphsim.runtime.io.zenoh_keys import CROSSING, MAP, STATUS, declare_publisher, vehicle_key
from graphsim.runtime.proto import pb

log = logging.getLogger("graphsim.runtime.apps.stream")

STARTUP_TIMEOUT_S = 120.0  # spawn, imports and model load on a loaded 2-core machine take seconds
REPLY_TIMEOUT_S = 2.0  # a status request a worker has not answered by then counts it unavailable
_RESTART_BACKOFF_S = 1.0  # between two starts of the same worker (a crash loop must not spin)
_STOP_GRACE_S = 3.0

# Parent -> worker messages (tuples in a list per pipe write):
_MESSAGE = "message"  # (kind value, vehicle, payload bytes, received_ns)
_DROP = "drop"  # (vehicle, kind value | None, DropReason value, error): dropped in the parent
_STATUS = "status"  # (request id,)
_VEHICLE_STATUS = "vehicle_status"  # (request id, key expression)
# Worker -> parent messages:
_READY = "ready"  # (pid,)
_FAILED = "failed"  # (error,): the worker could not start
_DECLARE = "declare"  # (vehicle,)
_PUT = "put"  # (vehicle, answer bytes, attachment bytes | None)
_UNDECLARE = "undeclare"  # (vehicle,)
_MAP_QUERY = "map_query"  # (vehicle,)
_REPLY = "reply"  # (request id, value)


def worker_of(vehicle: str, workers: int) -> int:
    """The worker index of ``vehicle``: CRC-32 of its UTF-8 id modulo ``workers`` (stable everywhere)."""
    return zlib.crc32(vehicle.encode()) % workers


@dataclass(frozen=True)
class WorkerSpec:
    """What a worker process is started with (pickled to it).

    Attributes:
        index: Its index (``worker_of`` value of its vehicles).
        config: The stream's settings.
        model_path: The ONNX file (the parent's resolved path).
        default_map: The serialised ``--map`` LaneMap, or ``None``.
        parent_pid: The parent's pid (``die_with_parent``).
        log_level: The parent's log level.
    """

    index: int
    config: StreamConfig
    model_path: str
    default_map: bytes | None
    parent_pid: int
    log_level: int


# --- worker side --------------------------------------------------------------------------------


class _Link:
    """The worker's end of its pipe to the parent (one thread sends)."""

    def __init__(self, conn: multiprocessing.connection.Connection) -> None:
        self._conn = conn

    def send(self, *message: Any) -> None:
        self._conn.send(message)


class _ParentPublisher:
    """A vehicle's publisher in a worker: the parent declares the zenoh one and puts for it."""

    def __init__(self, link: _Link, vehicle: str) -> None:
        self._link = link
        self._vehicle = vehicle
        link.send(_DECLARE, vehicle)

    def put(self, payload: bytes, attachment: bytes | None = None) -> None:
        self._link.send(_PUT, self._vehicle, payload, attachment)

    def undeclare(self) -> None:
        self._link.send(_UNDECLARE, self._vehicle)


class _WorkerCore(StreamCore):
    """A stream core whose transport is the parent: answers and map queries go up the pipe."""

    def __init__(self, config: StreamConfig, predictor: Predictor, default_map: pb.LaneMap | None, link: _Link) -> None:
        super().__init__(config, predictor, default_map)
        self._link = link

    def _declare_vehicle_publisher(self, name: str) -> _ParentPublisher:
        return _ParentPublisher(self._link, name)

    def _request_map(self, vehicle: str) -> None:
        self._link.send(_MAP_QUERY, vehicle)


def worker_main(spec: WorkerSpec, inbox: multiprocessing.connection.Connection, outbox: Any) -> None:
    """A worker process: build the core, then queue what the parent sends and serve rounds."""
    die_with_parent(spec.parent_pid)
    logging.basicConfig(
        level=spec.log_level, format=f"%(asctime)s graphsim-stream worker {spec.index} %(levelname)s %(message)s"
    )
    link = _Link(outbox)
    try:
        predictor = Predictor(spec.model_path, intra_op_threads=spec.config.intra_op_threads)
        default_map = None if spec.default_map is None else pb.LaneMap.FromString(spec.default_map)
        core = _WorkerCore(spec.config, predictor, default_map, link)
    except Exception as exc:  # reported to the parent, which fails its start with it
        link.send(_FAILED, f"{type(exc).__name__}: {exc}")
        return
    link.send(_READY, os.getpid())
    gc.collect()
    gc.freeze()  # as the parent does (serve): start-up objects stay out of full collections
    _serve(core, inbox, link)


def _serve(core: _WorkerCore, inbox: multiprocessing.connection.Connection, link: _Link) -> None:
    """The worker's one thread: take what the parent sent, serve a round, again, until its end closes.

    What arrives during a round waits in the pipe and is queued before the next round, so the round
    sees the same messages as the in-process worker thread would; one thread saves a wake-up and
    the GIL hand-over per message.
    """
    next_eviction_s = time.monotonic() + 0.5
    while True:
        try:
            # Idle: wait for the parent (a round's maps and eviction still run every 0.1 s).
            if inbox.poll(0.0 if core._queues.depth else 0.1):
                while True:
                    _take(core, inbox.recv(), link)
                    if not inbox.poll(0.0):
                        break
        except (EOFError, OSError):
            return
        next_eviction_s = core._work_once(0.0, next_eviction_s)


def _take(core: _WorkerCore, batch: list[tuple], link: _Link) -> None:
    """Queue the parent's messages and answer its requests."""
    for what, *args in batch:
        if what == _MESSAGE:
            kind, vehicle, payload, received_ns = args
            core.offer(MessageKind(kind), vehicle, payload, received_ns)
        elif what == _DROP:
            vehicle, kind, reason, error = args
            core._count_early_drop(vehicle, None if kind is None else MessageKind(kind), DropReason(reason), error)
        elif what == _STATUS:
            link.send(_REPLY, args[0], core.status_parts())
        elif what == _VEHICLE_STATUS:
            link.send(_REPLY, args[0], core.vehicle_statuses(args[1]))


# --- parent side --------------------------------------------------------------------------------

_PIPE_BYTES = 1 << 20  # a round's worth of frames (8 x 10 Hz x ~10 KB) waits in the pipe, not in the sender


def _widen_pipe(conn: multiprocessing.connection.Connection) -> None:
    """Ask Linux for a 1 MiB pipe buffer (64 KiB by default); the default where it refuses."""
    with contextlib.suppress(OSError, AttributeError):
        fcntl.fcntl(conn.fileno(), fcntl.F_SETPIPE_SZ, _PIPE_BYTES)


@dataclass
class _Slot:
    """One worker as the parent sees it: its process (replaced on a restart), pipes and outbox."""

    index: int
    process: Any = None
    to_worker: Any = None  # Connection, parent's sending end
    ready: threading.Event = field(default_factory=threading.Event)
    failure: str | None = None
    pending: deque = field(default_factory=deque)  # (message, payload bytes; None for a request)
    pending_bytes: int = 0
    pending_messages: int = 0
    sender: threading.Thread | None = None
    readers: list[threading.Thread] = field(default_factory=list)  # one per process started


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
        self._session = session
        self._on_map_sample = on_map_sample
        self._ctx = mp.get_context("spawn")
        self._slots = [_Slot(i) for i in range(config.workers)]
        self._cond = threading.Condition()  # guards every slot's pending messages and pipe; wakes senders
        self._stopping = threading.Event()
        self._started = threading.Event()
        self._start_error: str | None = None
        self._supervisor: threading.Thread | None = None
        self._requests: dict[int, tuple[threading.Event, list[Any]]] = {}
        self._request_ids = itertools.count()
        self._lock = threading.Lock()  # guards totals, restarts and requests
        self.totals = Counters(config.latency_samples)  # what is dropped in the parent itself
        self.restarts = 0

    # --- lifecycle ------------------------------------------------------------------------------

    def start(self) -> None:
        """Start every worker and wait until all are ready.

        Raises:
            GraphsimInputError: A worker could not start (its error in the message).
        """
        for slot in self._slots:
            slot.sender = threading.Thread(
                target=self._send_loop, args=(slot,), name=f"graphsim-stream-send-{slot.index}", daemon=True
            )
            slot.sender.start()
        self._supervisor = threading.Thread(target=self._supervise, name="graphsim-stream-workers", daemon=True)
        self._supervisor.start()
        self._started.wait()
        if self._start_error is not None:
            self.stop()
            raise GraphsimInputError(self._start_error)

    def stop(self) -> None:
        """Stop every worker (their queued messages are discarded), promptly."""
        self._stopping.set()
        with self._cond:
            self._cond.notify_all()
        if self._supervisor is not None:
            self._supervisor.join(_STOP_GRACE_S + 5.0)
            self._supervisor = None
        for slot in self._slots:
            if slot.sender is not None:
                slot.sender.join(2.0)
                slot.sender = None
            for reader in slot.readers:  # each undeclares its publishers once its worker's end closes
                reader.join(2.0)
            slot.readers.clear()

    def pids(self) -> list[int | None]:
        """The workers' current process ids (``None`` before the first start)."""
        with self._cond:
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

    def _spawn(self, slot: _Slot) -> None:
        from_parent, to_worker = self._ctx.Pipe(duplex=False)
        from_worker, to_parent = self._ctx.Pipe(duplex=False)
        for conn in (to_worker, to_parent):
            _widen_pipe(conn)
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
        reader = threading.Thread(
            target=self._read_loop,
            args=(slot, from_worker),
            name=f"graphsim-stream-read-{slot.index}",
            daemon=True,
        )
        reader.start()
        slot.readers = [r for r in slot.readers if r.is_alive()] + [reader]
        with self._cond:
            slot.process = process
            slot.to_worker = to_worker

    def _wait_ready(self, slot: _Slot) -> str | None:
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
        with self._cond:
            self._cond.notify_all()  # its sender may deliver what waited
        return None

    def _restart(self, slot: _Slot) -> None:
        """A worker died: say so loudly, count it, start it again (its vehicles start over)."""
        old = slot.process
        old.join(0.1)
        error = (
            f"worker {slot.index} (pid {old.pid}) exited with code {old.exitcode}; restarted, "
            f"its vehicles start over (history and counters)"
        )
        log.error("%s", error)
        with self._lock:
            self.restarts += 1
            self.totals.drop(DropReason.INTERNAL_ERROR, error)
        with self._cond:
            slot.to_worker.close()
            slot.to_worker = None
        while not self._stopping.is_set():
            self._spawn(slot)
            failure = self._wait_ready(slot)
            if failure is None:
                log.info("worker %d restarted (pid %d)", slot.index, slot.process.pid)
                return
            log.error("worker %d did not restart: %s; trying again", slot.index, failure)
            with self._cond:
                if slot.to_worker is not None:
                    slot.to_worker.close()
                    slot.to_worker = None
            stop_processes([slot.process])
            self._stopping.wait(_RESTART_BACKOFF_S)

    def _shutdown_workers(self) -> None:
        """SIGTERM every worker (it exits at once: what it still holds is discarded), SIGKILL a late one."""
        stop_processes([s.process for s in self._slots if s.process is not None], grace_s=_STOP_GRACE_S)
        with self._cond:
            for slot in self._slots:
                slot.pending.clear()
                slot.pending_messages = slot.pending_bytes = 0
                if slot.to_worker is not None:
                    slot.to_worker.close()
                    slot.to_worker = None

    # --- parent -> worker -------------------------------------------------------------------------

    def offer(self, kind: MessageKind, vehicle: str, payload: bytes, received_ns: int) -> None:
        """Hand a message to its vehicle's worker (from any transport thread; never blocks)."""
        slot = self._slots[worker_of(vehicle, len(self._slots))]
        if not self._enqueue(slot, (_MESSAGE, kind.value, vehicle, payload, received_ns), len(payload)):
            self._count_full(slot, kind)

    def count_drop(self, vehicle: str, kind: MessageKind | None, reason: DropReason, error: str) -> None:
        """A message of ``vehicle`` dropped in the parent: counted by its worker, in its status."""
        slot = self._slots[worker_of(vehicle, len(self._slots))]
        if not self._enqueue(slot, (_DROP, vehicle, None if kind is None else kind.value, reason.value, error), 0):
            self._count_full(slot, kind)

    def _enqueue(self, slot: _Slot, message: tuple, size: int) -> bool:
        """Queue a message for the slot's worker; False if ``queue_size`` / ``max_queued_bytes`` wait already."""
        with self._cond:
            if (
                slot.pending_messages >= self.config.queue_size
                or slot.pending_bytes + size > self.config.max_queued_bytes
            ):
                return False
            slot.pending.append((message, size))
            slot.pending_messages += 1
            slot.pending_bytes += size
            self._cond.notify_all()
        return True

    def _count_full(self, slot: _Slot, kind: MessageKind | None) -> None:
        with self._lock:
            if kind is MessageKind.TRACKS:
                self.totals.frames_received += 1
            elif kind is MessageKind.MAP:
                self.totals.maps_received += 1
            self.totals.drop(DropReason.QUEUE_FULL, f"worker {slot.index} is not taking messages")

    def _control(self, index: int, message: tuple) -> None:
        """Queue a request for a worker (outside the caps: a status query is never refused)."""
        slot = self._slots[index]
        with self._cond:
            slot.pending.append((message, None))
            self._cond.notify_all()

    def _send_loop(self, slot: _Slot) -> None:
        """Write the slot's waiting messages to its worker, a batch per write (one writer per pipe)."""
        while True:
            with self._cond:
                while not self._stopping.is_set() and (
                    not slot.pending or slot.to_worker is None or not slot.ready.is_set()
                ):
                    self._cond.wait(0.5)
                if self._stopping.is_set():
                    return
                batch = [m for m, _ in slot.pending]
                undelivered = sum(size is not None for _, size in slot.pending)  # requests not counted
                slot.pending.clear()
                slot.pending_messages = slot.pending_bytes = 0
                conn = slot.to_worker
            try:
                conn.send(batch)
            except (OSError, ValueError):  # the worker died (its restart is the supervisor's)
                with self._lock:
                    for _ in range(undelivered):
                        self.totals.drop(DropReason.INTERNAL_ERROR, f"worker {slot.index} died before taking a message")

    # --- worker -> parent -------------------------------------------------------------------------

    def _read_loop(self, slot: _Slot, conn: multiprocessing.connection.Connection) -> None:
        """Publish one worker process's answers and route its other messages until its end closes,
        then undeclare its publishers (answers it sent before dying are still published)."""
        publishers: dict[str, list[Any]] = {}  # vehicle -> [zenoh publisher, declarations]
        try:
            while True:
                try:
                    what, *args = conn.recv()
                except (EOFError, OSError):
                    return
                if what == _PUT:
                    vehicle, payload, attachment = args
                    entry = publishers.get(vehicle)
                    if entry is not None:
                        entry[0].put(payload, attachment=attachment)
                elif what == _DECLARE:
                    self._declare(publishers, args[0])
                elif what == _UNDECLARE:
                    self._undeclare(publishers, args[0])
                elif what == _MAP_QUERY:
                    self._session.get(
                        vehicle_key(self.config.prefix, args[0], MAP),
                        lambda reply: None if reply.ok is None else self._on_map_sample(reply.ok),
                        timeout=self.config.map_query_interval_s,
                    )
                elif what == _REPLY:
                    request_id, value = args
                    with self._lock:
                        waiting = self._requests.get(request_id)
                    if waiting is not None:
                        waiting[1].append(value)
                        waiting[0].set()
                elif what == _READY:
                    slot.ready.set()
                elif what == _FAILED:
                    slot.failure = args[0]
                    slot.ready.set()
        finally:
            conn.close()
            for publisher, _ in publishers.values():
                publisher.undeclare()

    def _declare(self, publishers: dict[str, list[Any]], vehicle: str) -> None:
        entry = publishers.get(vehicle)
        if entry is None:
            publisher = declare_publisher(self._session, vehicle_key(self.config.prefix, vehicle, CROSSING))
            publishers[vehicle] = [publisher, 1]
        else:  # forgotten and held again before the old declaration's undeclare arrived
            entry[1] += 1

    def _undeclare(self, publishers: dict[str, list[Any]], vehicle: str) -> None:
        entry = publishers.get(vehicle)
        if entry is None:
            return
        entry[1] -= 1
        if entry[1] == 0:
            del publishers[vehicle]
            entry[0].undeclare()

    # --- status -------------------------------------------------------------------------------------

    def _ask(self, indices: list[int], make: Callable[[int], tuple]) -> list[Any]:
        """Send one request to each worker in ``indices``; their replies (``None``: none in time,
        or the worker is being started)."""
        asked = []
        with self._lock:
            for index in indices:
                request_id = next(self._request_ids)
                self._requests[request_id] = (threading.Event(), [])
                asked.append((index, request_id))
        for index, request_id in asked:
            if self._slots[index].ready.is_set():
                self._control(index, make(request_id))
            else:
                self._requests[request_id][0].set()
        deadline = time.monotonic() + REPLY_TIMEOUT_S
        out = []
        for _, request_id in asked:
            event, value = self._requests[request_id]
            event.wait(max(0.0, deadline - time.monotonic()))
            with self._lock:
                del self._requests[request_id]
            out.append(value[0] if value else None)
        return out

    def status_parts(self) -> tuple[list[StatusParts], int]:
        """Every answering worker's share of the status plus the parent's own; how many did not answer."""
        replies = self._ask(list(range(len(self._slots))), lambda request_id: (_STATUS, request_id))
        with self._lock:
            totals = self.totals.copy()
        with self._cond:
            waiting = sum(s.pending_messages for s in self._slots)
            waiting_bytes = sum(s.pending_bytes for s in self._slots)
        own = StatusParts(totals, (), 0, 0, 0, 0, waiting, waiting_bytes)
        return [*(r for r in replies if r is not None), own], sum(r is None for r in replies)

    def vehicle_statuses(self, asked: str) -> list[tuple[str, dict[str, Any]]]:
        """``(key, status)`` of every held vehicle whose status key intersects ``asked``."""
        replies = self._ask(list(range(len(self._slots))), lambda request_id: (_VEHICLE_STATUS, request_id, asked))
        return sorted((pair for r in replies if r is not None for pair in r), key=lambda pair: pair[0])

    def vehicle_status(self, vehicle: str) -> dict[str, Any] | None:
        """One vehicle's status from its worker, ``None`` if not held (or its worker did not answer)."""
        key = vehicle_key(self.config.prefix, vehicle, STATUS)
        (reply,) = self._ask(
            [worker_of(vehicle, len(self._slots))], lambda request_id: (_VEHICLE_STATUS, request_id, key)
        )
        return None if not reply else reply[0][1]
