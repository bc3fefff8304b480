"""The parent's side of ``graphsim-stream --workers N``: which worker a vehicle belongs to, the
messages waiting for each worker and the thread that writes them, the threads that publish each
worker's answers, and the status requests asked of the workers
(see :mod:`~graphsim.runtime.apps.stream_workers`, which starts and restarts the processes).
"""

from __future__ import annotations

import contextlib
import fcntl
import itertools
import multiprocessing.connection
import threading
import time
import zlib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from graphsim.runtime.apps import stream_worker as w
from graphsim.runtime.apps.stream_config import StreamConfig
from graphsim.runtime.apps.stream_queues import MessageKind
from graphsim.runtime.apps.stream_status import Counters, StatusParts
from graphsim.runtime.inference.state import DropReason
from graphsim.runtime.io.zenoh_keys import CROSSING, MAP, STATUS, declare_publisher, vehicle_key

REPLY_TIMEOUT_S = 2.0  # a status request a worker has not answered by then counts it unavailable
_PIPE_BYTES = 1 << 20  # a round's worth of frames (8 x 10 Hz x ~10 KB) waits in the pipe, not in the sender


def worker_of(vehicle: str, workers: int) -> int:
    """The worker index of ``vehicle``: CRC-32 of its UTF-8 id modulo ``workers`` (stable everywhere)."""
    return zlib.crc32(vehicle.encode()) % workers


def widen_pipe(conn: multiprocessing.connection.Connection) -> None:
    """Ask Linux for a 1 MiB pipe buffer (64 KiB by default); the default where it refuses."""
    with contextlib.suppress(OSError, AttributeError):
        fcntl.fcntl(conn.fileno(), fcntl.F_SETPIPE_SZ, _PIPE_BYTES)


@dataclass
class WorkerSlot:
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


class WorkerRouter:
    """Messages between the parent's zenoh session and its worker processes.

    Args:
        config: The stream's settings (``workers`` slots).
        session: The parent's zenoh session: answers are published and maps queried on it.
        on_map_sample: Called with each map query reply sample (the server queues it as a map).
        stopping: Set when the pool stops (the sender threads end).
    """

    def __init__(
        self,
        config: StreamConfig,
        session: zenoh.Session,
        on_map_sample: Callable[[zenoh.Sample], None],
        stopping: threading.Event,
    ) -> None:
        self.config = config
        self._session = session
        self._on_map_sample = on_map_sample
        self._stopping = stopping
        self.slots = [WorkerSlot(i) for i in range(config.workers)]
        self.cond = threading.Condition()  # guards every slot's pending messages and pipe; wakes senders
        self.lock = threading.Lock()  # guards totals and requests
        self.totals = Counters(config.latency_samples)  # what is dropped in the parent itself
        self._requests: dict[int, tuple[threading.Event, list[Any]]] = {}
        self._request_ids = itertools.count()

    def start_senders(self) -> None:
        """One sender thread per slot (until ``stopping``)."""
        for slot in self.slots:
            slot.sender = threading.Thread(
                target=self._send_loop, args=(slot,), name=f"graphsim-stream-send-{slot.index}", daemon=True
            )
            slot.sender.start()

    def join(self) -> None:
        """Wait for the sender and reader threads (after ``stopping`` and the workers' ends)."""
        for slot in self.slots:
            if slot.sender is not None:
                slot.sender.join(2.0)
                slot.sender = None
            for reader in slot.readers:  # each undeclares its publishers once its worker's end closes
                reader.join(2.0)
            slot.readers.clear()

    def attach(
        self, slot: WorkerSlot, process: Any, to_worker: multiprocessing.connection.Connection, from_worker: Any
    ) -> None:
        """A started process of ``slot``: read its end, send to it once it is ready."""
        reader = threading.Thread(
            target=self._read_loop,
            args=(slot, from_worker),
            name=f"graphsim-stream-read-{slot.index}",
            daemon=True,
        )
        reader.start()
        slot.readers = [r for r in slot.readers if r.is_alive()] + [reader]
        with self.cond:
            slot.process = process
            slot.to_worker = to_worker

    def detach(self, slot: WorkerSlot) -> None:
        """Close the pipe to the slot's process (it died or is stopped); messages wait for the next."""
        with self.cond:
            if slot.to_worker is not None:
                slot.to_worker.close()
                slot.to_worker = None

    def wake_senders(self) -> None:
        with self.cond:
            self.cond.notify_all()

    def discard_pending(self) -> None:
        """Drop every waiting message and close every pipe (the pool stops)."""
        with self.cond:
            for slot in self.slots:
                slot.pending.clear()
                slot.pending_messages = slot.pending_bytes = 0
        for slot in self.slots:
            self.detach(slot)

    # --- parent -> worker -------------------------------------------------------------------------

    def offer(self, kind: MessageKind, vehicle: str, payload: bytes, received_ns: int) -> None:
        """Hand a message to its vehicle's worker (from any transport thread; never blocks)."""
        slot = self.slots[worker_of(vehicle, len(self.slots))]
        if not self._enqueue(slot, (w.MESSAGE, kind.value, vehicle, payload, received_ns), len(payload)):
            self._count_full(slot, kind)

    def count_drop(self, vehicle: str, kind: MessageKind | None, reason: DropReason, error: str) -> None:
        """A message of ``vehicle`` dropped in the parent: counted by its worker, in its status."""
        slot = self.slots[worker_of(vehicle, len(self.slots))]
        if not self._enqueue(slot, (w.DROP, vehicle, None if kind is None else kind.value, reason.value, error), 0):
            self._count_full(slot, kind)

    def _enqueue(self, slot: WorkerSlot, message: tuple, size: int) -> bool:
        """Queue a message for the slot's worker; False if ``queue_size`` / ``max_queued_bytes`` wait already."""
        with self.cond:
            if (
                slot.pending_messages >= self.config.queue_size
                or slot.pending_bytes + size > self.config.max_queued_bytes
            ):
                return False
            slot.pending.append((message, size))
            slot.pending_messages += 1
            slot.pending_bytes += size
            self.cond.notify_all()
        return True

    def _count_full(self, slot: WorkerSlot, kind: MessageKind | None) -> None:
        with self.lock:
            if kind is MessageKind.TRACKS:
                self.totals.frames_received += 1
            elif kind is MessageKind.MAP:
                self.totals.maps_received += 1
            self.totals.drop(DropReason.QUEUE_FULL, f"worker {slot.index} is not taking messages")

    def _control(self, index: int, message: tuple) -> None:
        """Queue a request for a worker (outside the caps: a status query is never refused)."""
        slot = self.slots[index]
        with self.cond:
            slot.pending.append((message, None))
            self.cond.notify_all()

    def _send_loop(self, slot: WorkerSlot) -> None:
        """Write the slot's waiting messages to its worker, a batch per write (one writer per pipe)."""
        while True:
            with self.cond:
                while not self._stopping.is_set() and (
                    not slot.pending or slot.to_worker is None or not slot.ready.is_set()
                ):
                    self.cond.wait(0.5)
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
                with self.lock:
                    for _ in range(undelivered):
                        self.totals.drop(DropReason.INTERNAL_ERROR, f"worker {slot.index} died before taking a message")

    # --- worker -> parent -------------------------------------------------------------------------

    def _read_loop(self, slot: WorkerSlot, conn: multiprocessing.connection.Connection) -> None:
        """Publish one worker process's answers and route its other messages until its end closes,
        then undeclare its publishers (answers it sent before dying are still published)."""
        publishers: dict[str, list[Any]] = {}  # vehicle -> [zenoh publisher, declarations]
        try:
            while True:
                try:
                    what, *args = conn.recv()
                except (EOFError, OSError):
                    return
                if what == w.PUT:
                    vehicle, payload, attachment = args
                    entry = publishers.get(vehicle)
                    if entry is not None:
                        entry[0].put(payload, attachment=attachment)
                elif what == w.DECLARE:
                    self._declare(publishers, args[0])
                elif what == w.UNDECLARE:
                    self._undeclare(publishers, args[0])
                elif what == w.MAP_QUERY:
                    self._session.get(
                        vehicle_key(self.config.prefix, args[0], MAP),
                        lambda reply: None if reply.ok is None else self._on_map_sample(reply.ok),
                        timeout=self.config.map_query_interval_s,
                    )
                elif what == w.REPLY:
                    request_id, value = args
                    with self.lock:
                        waiting = self._requests.get(request_id)
                    if waiting is not None:
                        waiting[1].append(value)
                        waiting[0].set()
                elif what == w.READY:
                    slot.ready.set()
                elif what == w.FAILED:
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
        with self.lock:
            for index in indices:
                request_id = next(self._request_ids)
                self._requests[request_id] = (threading.Event(), [])
                asked.append((index, request_id))
        for index, request_id in asked:
            if self.slots[index].ready.is_set():
                self._control(index, make(request_id))
            else:
                self._requests[request_id][0].set()
        deadline = time.monotonic() + REPLY_TIMEOUT_S
        out = []
        for _, request_id in asked:
            event, value = self._requests[request_id]
            event.wait(max(0.0, deadline - time.monotonic()))
            with self.lock:
                del self._requests[request_id]
            out.append(value[0] if value else None)
        return out

    def status_parts(self) -> tuple[list[StatusParts], int]:
        """Every answering worker's share of the status plus the parent's own; how many did not answer."""
        replies = self._ask(list(range(len(self.slots))), lambda request_id: (w.STATUS, request_id))
        with self.lock:
            totals = self.totals.copy()
        with self.cond:
            waiting = sum(s.pending_messages for s in self.slots)
            waiting_bytes = sum(s.pending_bytes for s in self.slots)
        own = StatusParts(totals, (), 0, 0, 0, 0, waiting, waiting_bytes)
        return [*(r for r in replies if r is not None), own], sum(r is None for r in replies)

    def vehicle_statuses(self, asked: str) -> list[tuple[str, dict[str, Any]]]:
        """``(key, status)`` of every held vehicle whose status key intersects ``asked``."""
        replies = self._ask(list(range(len(self.slots))), lambda request_id: (w.VEHICLE_STATUS, request_id, asked))
        return sorted((pair for r in replies if r is not None for pair in r), key=lambda pair: pair[0])

    def vehicle_status(self, vehicle: str) -> dict[str, Any] | None:
        """One vehicle's status from its worker, ``None`` if not held (or its worker did not answer)."""
        key = vehicle_key(self.config.prefix, vehicle, STATUS)
        (reply,) = self._ask(
            [worker_of(vehicle, len(self.slots))], lambda request_id: (w.VEHICLE_STATUS, request_id, key)
        )
        return None if not reply else reply[0][1]
