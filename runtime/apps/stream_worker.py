"""A worker process of ``graphsim-stream --workers N`` (see :mod:`~graphsim.runtime.apps.stream_workers`).

It runs a whole :class:`~graphsim.runtime.apps.stream_core.StreamCore` of its own (predictor,
queues, admission, rounds, freshness bound, batching, counters) whose transport is its parent: the
messages the parent receives come down one pipe, the answers, publisher declarations and map
queries go up another, each message a tuple whose first item is one of the tags below.

Settling: after each pass of its loop the worker tells the parent, per vehicle and kind, how many
of the parent's messages it has *settled* (counted: dropped on arrival, shedding an older frame,
or served in a round). What the parent sent and a dead worker had not settled was lost with it;
the parent counts it (``internal_error``) and the next process of the slot counts it in the
vehicle's status as well (:data:`VEHICLE_DROPS`), as it does the parent's ``queue_full`` drops.
"""

from __future__ import annotations

import gc
import logging
import multiprocessing.connection
import os
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

from graphsim.runtime.apps.stream_config import StreamConfig
from graphsim.runtime.apps.stream_core import StreamCore
from graphsim.runtime.apps.stream_queues import MessageKind, QueuedMessage
from graphsim.runtime.apps.stream_status import Counters
from graphsim.runtime.common.shutdown import die_with_parent
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.inference.state import DropReason
from graphsim.runtime.proto import pb

# Parent -> worker messages (tuples in a list per pipe write):
MESSAGE = "message"  # (kind value, vehicle, payload bytes, received_ns)
DROP = "drop"  # (vehicle, kind value | None, DropReason value, error): dropped in the parent
STATUS = "status"  # (request id,)
VEHICLE_STATUS = "vehicle_status"  # (request id, key expression)
# ({(vehicle, kind value | None, DropReason value): (count, error)},): already in the parent's
# totals; counted in the vehicles' own counters only (carried until a vehicle not held is admitted)
VEHICLE_DROPS = "vehicle_drops"
# Worker -> parent messages:
READY = "ready"  # (pid,)
FAILED = "failed"  # (error,): the worker could not start
DECLARE = "declare"  # (vehicle,)
PUT = "put"  # (vehicle, answer bytes, attachment bytes | None)
UNDECLARE = "undeclare"  # (vehicle,)
MAP_QUERY = "map_query"  # (vehicle,)
REPLY = "reply"  # (request id, value)
SETTLED = "settled"  # ({(vehicle, kind value | None): count},): parent messages counted since the last

_CARRIED_VEHICLES = 4096  # vehicles whose parent-side drops wait for their admission (oldest forgotten)

DropCounts = dict[tuple[str, str | None, str], tuple[int, str]]  # the VEHICLE_DROPS payload


@dataclass(frozen=True)
class WorkerSpec:
    """What a worker process is started with (pickled to it).

    Attributes:
        index: Its index in the pool (the worker its vehicles are assigned to).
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
        link.send(DECLARE, vehicle)

    def put(self, payload: bytes, attachment: bytes | None = None) -> None:
        self._link.send(PUT, self._vehicle, payload, attachment)

    def undeclare(self) -> None:
        self._link.send(UNDECLARE, self._vehicle)


class _WorkerCore(StreamCore):
    """A stream core whose transport is the parent: answers and map queries go up the pipe."""

    def __init__(self, config: StreamConfig, predictor: Predictor, default_map: pb.LaneMap | None, link: _Link) -> None:
        super().__init__(config, predictor, default_map)
        self._link = link
        self.settled: dict[tuple[str, str | None], int] = {}  # since the last SETTLED (this thread's only)
        self._carried: OrderedDict[str, list[tuple[str | None, str, int, str]]] = OrderedDict()

    def settle(self, vehicle: str, kind: str | None, n: int = 1) -> None:
        key = (vehicle, kind)
        self.settled[key] = self.settled.get(key, 0) + n

    def offer(self, kind: MessageKind, vehicle: str, payload: Any, received_ns: int) -> None:
        depth = self._queues.depth
        super().offer(kind, vehicle, payload, received_ns)
        if self._queues.depth == depth:  # dropped, or queued shedding an older frame: one settled either way
            self.settle(vehicle, kind.value)

    def _serve_round(self, served: list[tuple[str, list[QueuedMessage]]]) -> None:
        try:
            super()._serve_round(served)
        finally:  # counted, as answers or drops (a round's own failure is an internal_error)
            for vehicle, messages in served:
                for m in messages:
                    self.settle(vehicle, m.kind.value)

    def count_vehicle_drops(self, drops: DropCounts) -> None:
        """Count the parent's drops in the vehicles' own counters (not in totals: the parent's)."""
        with self._lock:
            for (vehicle, kind, reason), (n, error) in drops.items():
                v = self._vehicles.get(vehicle)
                if v is not None:
                    count_drops(v.counters, kind, DropReason(reason), n, error)
                    continue
                self._carried.setdefault(vehicle, []).append((kind, reason, n, error))
                self._carried.move_to_end(vehicle)
                if len(self._carried) > _CARRIED_VEHICLES:
                    self._carried.popitem(last=False)

    def _admit(self, name: str, messages: int) -> Any:
        v = super()._admit(name, messages)
        if self._carried:
            with self._lock:
                for kind, reason, n, error in self._carried.pop(name, ()):
                    count_drops(v.counters, kind, DropReason(reason), n, error)
        return v

    def _declare_vehicle_publisher(self, name: str) -> _ParentPublisher:
        return _ParentPublisher(self._link, name)

    def _request_map(self, vehicle: str) -> None:
        self._link.send(MAP_QUERY, vehicle)


def count_drops(counters: Counters, kind: str | None, reason: DropReason, n: int, error: str) -> None:
    """Count ``n`` messages of ``kind`` (a ``MessageKind`` value; ``None``: a side input) dropped for ``reason``."""
    if kind == MessageKind.TRACKS.value:
        counters.frames_received += n
    elif kind == MessageKind.MAP.value:
        counters.maps_received += n
    counters.drop(reason, error)
    counters.dropped[reason] += n - 1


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
        link.send(FAILED, f"{type(exc).__name__}: {exc}")
        return
    link.send(READY, os.getpid())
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
            # Idle: wait for the parent (a round's maps and eviction still run every 0.1 s), or
            # for the turn of a new vehicle that waits.
            if inbox.poll(min(0.1, core._queues.servable_in_s())):
                while True:
                    _take(core, inbox.recv(), link)
                    if not inbox.poll(0.0):
                        break
        except (EOFError, OSError):
            return
        next_eviction_s = core._work_once(0.0, next_eviction_s)
        if core.settled:
            link.send(SETTLED, core.settled)
            core.settled = {}


def _take(core: _WorkerCore, batch: list[tuple], link: _Link) -> None:
    """Queue the parent's messages and answer its requests."""
    for what, *args in batch:
        if what == MESSAGE:
            kind, vehicle, payload, received_ns = args
            core.offer(MessageKind(kind), vehicle, payload, received_ns)
        elif what == DROP:
            vehicle, kind, reason, error = args
            core._count_early_drop(vehicle, None if kind is None else MessageKind(kind), DropReason(reason), error)
            core.settle(vehicle, kind)
        elif what == VEHICLE_DROPS:
            core.count_vehicle_drops(args[0])
        elif what == STATUS:
            link.send(REPLY, args[0], core.status_parts())
        elif what == VEHICLE_STATUS:
            link.send(REPLY, args[0], core.vehicle_statuses(args[1]))
