"""The parent's side of ``graphsim-stream --workers N``: which worker a vehicle belongs to, the
messages waiting for each worker and the thread that writes them, the threads that publish each
worker's answers, and the status requests asked of the workers
(see :mod:`~graphsim.runtime.apps.stream_workers`, which starts and restarts the processes).

Credit: at most ``max_waiting_frames`` tracks frames of a vehicle are on the way to its worker
(waiting to be written, in the pipe, or queued there, until the worker settles them). A newer frame
waits here instead, with the vehicle's later messages behind it, and beyond ``max_waiting_frames``
waiting frames the oldest is shed here (``shed``, counted for the vehicle as its worker would):
a bursting vehicle's frames that its worker would shed on arrival are never pickled, written or
read, and the burst costs its worker the frames it can use.
"""

from __future__ import annotations

import contextlib
import fcntl
import itertools
import multiprocessing.connection
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from graphsim.runtime.apps import stream_worker as w
from graphsim.runtime.apps.stream_assignment import VehicleAssignment
from graphsim.runtime.apps.stream_config import StreamConfig
from graphsim.runtime.apps.stream_queues import MessageKind
from graphsim.runtime.apps.stream_status import Counters, StatusParts
from graphsim.runtime.inference.state import DropReason
from graphsim.runtime.io.zenoh_keys import CROSSING, MAP, STATUS, declare_publisher, vehicle_key

_UNREPORTED_KEYS = 4096  # (vehicle, kind, reason) drop counts waiting for a worker (more: totals only)
_DRAIN_S = 5.0  # a dead worker's reader publishes what it had sent before its losses are counted
REPLY_TIMEOUT_S = 2.0  # a status request a worker has not answered by then counts it unavailable
_PIPE_BYTES = 1 << 20  # a round's worth of frames (8 x 10 Hz x ~10 KB) waits in the pipe, not in the sender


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
    # Sent to the current process and not settled by it: (vehicle, kind value | None) -> messages.
    in_flight: dict[tuple[str, str | None], int] = field(default_factory=dict)
    # Dropped in the parent, for the vehicles' own counters: the next batch takes them to the worker.
    unreported: w.DropCounts = field(default_factory=dict)
    # Tracks frames (and drops of them) written or waiting to be, not settled: vehicle -> count.
    frames_out: dict[str, int] = field(default_factory=dict)
    # Messages held back by the vehicle's credit (module docstring): vehicle -> (message, bytes), oldest first.
    held: dict[str, deque] = field(default_factory=dict)
    held_messages: int = 0
    held_bytes: int = 0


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
        self.cond = threading.Condition()  # guards every slot's pending messages and pipe, and the assignment
        # Which worker each vehicle belongs to; one back within idle_eviction_s returns to its worker.
        self.assignment = VehicleAssignment(config.workers, remember_s=config.idle_eviction_s)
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
        in_flight: dict[tuple[str, str | None], int] = {}
        reader = threading.Thread(
            target=self._read_loop,
            args=(slot, from_worker, in_flight),
            name=f"graphsim-stream-read-{slot.index}",
            daemon=True,
        )
        reader.start()
        slot.readers = [r for r in slot.readers if r.is_alive()] + [reader]
        with self.cond:
            slot.process = process
            slot.to_worker = to_worker
            slot.in_flight = in_flight

    def count_lost(self, slot: WorkerSlot) -> int:
        """The slot's process died (and was detached): count, per vehicle, the messages it had not
        settled; how many. Waits for its reader, which settles and publishes what it had sent."""
        for reader in slot.readers:
            reader.join(_DRAIN_S)
        with self.cond:  # emptied in place: a reader still draining settles nothing twice
            lost = dict(slot.in_flight)
            slot.in_flight.clear()
        error = f"worker {slot.index} died before it counted the message"
        with self.lock:
            for (_, kind), n in lost.items():
                w.count_drops(self.totals, kind, DropReason.INTERNAL_ERROR, n, error)
        with self.cond:
            for (vehicle, kind), n in lost.items():
                self._unreported(slot, vehicle, kind, DropReason.INTERNAL_ERROR, n, error)
                self.assignment.release(vehicle, time.monotonic(), n)
                if kind == MessageKind.TRACKS.value:
                    self._return_credit(slot, vehicle, n)
        return sum(lost.values())

    def _unreported(
        self,
        slot: WorkerSlot,
        vehicle: str,
        kind: str | None,
        reason: DropReason,
        n: int,
        error: str,
        notify: bool = True,
    ) -> None:
        """Keep a parent-side drop for the vehicle's worker to count (called with ``cond`` held)."""
        key = (vehicle, kind, reason.value)
        if key in slot.unreported:
            slot.unreported[key] = (slot.unreported[key][0] + n, error)
        elif len(slot.unreported) < _UNREPORTED_KEYS:
            slot.unreported[key] = (n, error)
        if notify:
            self.cond.notify_all()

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
                slot.held.clear()
                slot.held_messages = slot.held_bytes = 0
                slot.frames_out.clear()
        for slot in self.slots:
            self.detach(slot)

    # --- parent -> worker -------------------------------------------------------------------------

    def offer(self, kind: MessageKind, vehicle: str, payload: bytes, received_ns: int) -> None:
        """Hand a message to its vehicle's worker (from any transport thread; never blocks)."""
        message = (w.MESSAGE, kind.value, vehicle, payload, received_ns)
        slot = self._enqueue(vehicle, message, len(payload))
        if slot is not None:
            self._count_full(slot, vehicle, kind)

    def count_drop(self, vehicle: str, kind: MessageKind | None, reason: DropReason, error: str) -> None:
        """A message of ``vehicle`` dropped in the parent: counted by its worker, in its status."""
        message = (w.DROP, vehicle, None if kind is None else kind.value, reason.value, error)
        slot = self._enqueue(vehicle, message, 0)
        if slot is not None:
            self._count_full(slot, vehicle, kind)

    def worker_of(self, vehicle: str) -> int | None:
        """The worker ``vehicle`` belongs to (or last did); ``None`` for an id not seen or long forgotten."""
        with self.cond:
            return self.assignment.worker_of(vehicle)

    def _enqueue(self, vehicle: str, message: tuple, size: int) -> WorkerSlot | None:
        """Queue a message (or a drop) for the vehicle's worker, or hold it back for the vehicle's
        credit (module docstring); ``None`` if taken, else the slot whose ``queue_size`` /
        ``max_queued_bytes`` wait already."""
        with self.cond:
            slot = self.slots[self.assignment.route(vehicle, time.monotonic())]
            if (
                slot.pending_messages + slot.held_messages >= self.config.queue_size
                or slot.pending_bytes + slot.held_bytes + size > self.config.max_queued_bytes
            ):
                self.assignment.release(vehicle, time.monotonic(), 0)  # nothing of it on the way: inactive unless held
                return slot
            self.assignment.hold(vehicle, slot.index)  # until its worker settles it (or dies with it)
            held = slot.held.get(vehicle)
            if held is None and not (_is_frame(message) and self._out_of_credit(slot, vehicle)):
                self._push(slot, vehicle, message, size)
                return None
            if held is None:
                held = slot.held[vehicle] = deque()
            held.append((message, size))
            slot.held_messages += 1
            slot.held_bytes += size
            shed = _is_frame(message) and self._shed_oldest(slot, vehicle, held)
        if shed:
            self._count_shed(slot, vehicle)
        return None

    def _out_of_credit(self, slot: WorkerSlot, vehicle: str) -> bool:
        return slot.frames_out.get(vehicle, 0) >= self.config.max_waiting_frames

    def _push(self, slot: WorkerSlot, vehicle: str, message: tuple, size: int) -> None:
        """Queue a message for the sender (called with ``cond`` held)."""
        slot.pending.append((message, size))
        slot.pending_messages += 1
        slot.pending_bytes += size
        if _in_flight_key(message)[1] == MessageKind.TRACKS.value:
            slot.frames_out[vehicle] = slot.frames_out.get(vehicle, 0) + 1
        self.cond.notify_all()

    def _shed_oldest(self, slot: WorkerSlot, vehicle: str, held: deque) -> bool:
        """Drop the oldest held frame of ``vehicle`` if more than ``max_waiting_frames`` are held
        (called with ``cond`` held); whether one was dropped."""
        frames = [item for item in held if _is_frame(item[0])]
        if len(frames) <= self.config.max_waiting_frames:
            return False
        oldest = frames[0]
        held.remove(oldest)
        slot.held_messages -= 1
        slot.held_bytes -= oldest[1]
        self.assignment.release(vehicle, time.monotonic())
        return True

    def _count_shed(self, slot: WorkerSlot, vehicle: str) -> None:
        """A frame of ``vehicle`` shed in the parent: in the totals here, in its own counters by its worker."""
        error = f"more than max_waiting_frames {self.config.max_waiting_frames} frames waited; the oldest was dropped"
        kind = MessageKind.TRACKS.value
        with self.lock:
            w.count_drops(self.totals, kind, DropReason.SHED, 1, error)
        with self.cond:  # reported with the next batch (the sender looks at least every 0.5 s)
            self._unreported(slot, vehicle, kind, DropReason.SHED, 1, error, notify=False)

    def _return_credit(self, slot: WorkerSlot, vehicle: str, n: int) -> None:
        """``n`` frames of ``vehicle`` settled (or lost): send what its credit now allows (``cond`` held)."""
        out = slot.frames_out.get(vehicle, 0) - n
        if out > 0:
            slot.frames_out[vehicle] = out
        else:
            slot.frames_out.pop(vehicle, None)
        held = slot.held.get(vehicle)
        while held and not (_is_frame(held[0][0]) and self._out_of_credit(slot, vehicle)):
            message, size = held.popleft()
            slot.held_messages -= 1
            slot.held_bytes -= size
            self._push(slot, vehicle, message, size)
        if held is not None and not held:
            del slot.held[vehicle]

    def _count_full(self, slot: WorkerSlot, vehicle: str, kind: MessageKind | None) -> None:
        error = f"worker {slot.index} is not taking messages"
        kind_value = None if kind is None else kind.value
        with self.lock:
            w.count_drops(self.totals, kind_value, DropReason.QUEUE_FULL, 1, error)
        with self.cond:
            self._unreported(slot, vehicle, kind_value, DropReason.QUEUE_FULL, 1, error)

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
                    not (slot.pending or slot.unreported) or slot.to_worker is None or not slot.ready.is_set()
                ):
                    self.cond.wait(0.5)
                if self._stopping.is_set():
                    return
                batch = [(w.VEHICLE_DROPS, slot.unreported)] if slot.unreported else []
                slot.unreported = {}
                for message, size in slot.pending:
                    batch.append(message)
                    if size is not None:  # a vehicle's message (a request is not settled)
                        key = _in_flight_key(message)
                        slot.in_flight[key] = slot.in_flight.get(key, 0) + 1
                slot.pending.clear()
                slot.pending_messages = slot.pending_bytes = 0
                conn = slot.to_worker
            # A failed write means the worker died: what it held is counted by count_lost.
            with contextlib.suppress(OSError, ValueError):
                conn.send(batch)

    # --- worker -> parent -------------------------------------------------------------------------

    def _read_loop(
        self,
        slot: WorkerSlot,
        conn: multiprocessing.connection.Connection,
        in_flight: dict[tuple[str, str | None], int],
    ) -> None:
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
                elif what == w.SETTLED:
                    with self.cond:
                        for key, n in args[0].items():
                            had = in_flight.get(key, 0)  # none once counted lost (a late reader)
                            if had > n:
                                in_flight[key] = had - n
                            else:
                                in_flight.pop(key, None)
                            self.assignment.release(key[0], time.monotonic(), min(n, had))
                            if key[1] == MessageKind.TRACKS.value:
                                self._return_credit(slot, key[0], min(n, had))
                elif what == w.DECLARE:
                    self._declare(publishers, args[0], slot.index)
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
            with self.cond:  # the process is gone: it holds none of them any more
                for vehicle, (_, declarations) in publishers.items():
                    self.assignment.release(vehicle, time.monotonic(), declarations)
            for publisher, _ in publishers.values():
                publisher.undeclare()

    def _declare(self, publishers: dict[str, list[Any]], vehicle: str, index: int) -> None:
        with self.cond:  # held by worker ``index``: the vehicle stays there until forgotten
            self.assignment.hold(vehicle, index)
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
        with self.cond:
            self.assignment.release(vehicle, time.monotonic())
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

    def status_parts(self) -> tuple[list[StatusParts], list[int | None]]:
        """Every answering worker's share of the status plus the parent's own; per worker the vehicles
        it holds (``None``: it did not answer)."""
        replies = self._ask(list(range(len(self.slots))), lambda request_id: (w.STATUS, request_id))
        with self.lock:
            totals = self.totals.copy()
        with self.cond:
            waiting = sum(s.pending_messages + s.held_messages for s in self.slots)
            waiting_bytes = sum(s.pending_bytes + s.held_bytes for s in self.slots)
        own = StatusParts(totals, (), 0, 0, 0, 0, waiting, waiting_bytes)
        held = [None if r is None else len(r.vehicle_ids) for r in replies]
        return [*(r for r in replies if r is not None), own], held

    def vehicle_statuses(self, asked: str) -> list[tuple[str, dict[str, Any]]]:
        """``(key, status)`` of every held vehicle whose status key intersects ``asked``."""
        replies = self._ask(list(range(len(self.slots))), lambda request_id: (w.VEHICLE_STATUS, request_id, asked))
        return sorted((pair for r in replies if r is not None for pair in r), key=lambda pair: pair[0])

    def vehicle_status(self, vehicle: str) -> dict[str, Any] | None:
        """One vehicle's status from its worker, ``None`` if not held (or its worker did not answer)."""
        index = self.worker_of(vehicle)
        if index is None:
            return None
        key = vehicle_key(self.config.prefix, vehicle, STATUS)
        (reply,) = self._ask([index], lambda request_id: (w.VEHICLE_STATUS, request_id, key))
        return None if not reply else reply[0][1]


def _is_frame(message: tuple) -> bool:
    """Whether a parent -> worker message is a tracks frame (a MESSAGE of kind tracks)."""
    return message[0] == w.MESSAGE and message[1] == MessageKind.TRACKS.value


def _in_flight_key(message: tuple) -> tuple[str, str | None]:
    """``(vehicle, kind value | None)`` of a MESSAGE or DROP tuple (as the worker settles it)."""
    if message[0] == w.MESSAGE:
        return message[2], message[1]
    return message[1], message[2]
