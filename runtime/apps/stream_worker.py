"""A worker process of ``graphsim-stream --workers N`` (see :mod:`~graphsim.runtime.apps.stream_workers`).

It runs a whole :class:`~graphsim.runtime.apps.stream_core.StreamCore` of its own (predictor,
queues, admission, rounds, freshness bound, batching, counters) whose transport is its parent: the
messages the parent receives come down one pipe, the answers, publisher declarations and map
queries go up another, each message a tuple whose first item is one of the tags below.
"""

from __future__ import annotations

import gc
import logging
import multiprocessing.connection
import os
import time
from dataclasses import dataclass
from typing import Any

from graphsim.runtime.apps.stream_config import StreamConfig
from graphsim.runtime.apps.stream_core import StreamCore
from graphsim.runtime.apps.stream_queues import MessageKind
from graphsim.runtime.common.shutdown import die_with_parent
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.inference.state import DropReason
from graphsim.runtime.proto import pb

# Parent -> worker messages (tuples in a list per pipe write):
MESSAGE = "message"  # (kind value, vehicle, payload bytes, received_ns)
DROP = "drop"  # (vehicle, kind value | None, DropReason value, error): dropped in the parent
STATUS = "status"  # (request id,)
VEHICLE_STATUS = "vehicle_status"  # (request id, key expression)
# Worker -> parent messages:
READY = "ready"  # (pid,)
FAILED = "failed"  # (error,): the worker could not start
DECLARE = "declare"  # (vehicle,)
PUT = "put"  # (vehicle, answer bytes, attachment bytes | None)
UNDECLARE = "undeclare"  # (vehicle,)
MAP_QUERY = "map_query"  # (vehicle,)
REPLY = "reply"  # (request id, value)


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

    def _declare_vehicle_publisher(self, name: str) -> _ParentPublisher:
        return _ParentPublisher(self._link, name)

    def _request_map(self, vehicle: str) -> None:
        self._link.send(MAP_QUERY, vehicle)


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
        if what == MESSAGE:
            kind, vehicle, payload, received_ns = args
            core.offer(MessageKind(kind), vehicle, payload, received_ns)
        elif what == DROP:
            vehicle, kind, reason, error = args
            core._count_early_drop(vehicle, None if kind is None else MessageKind(kind), DropReason(reason), error)
        elif what == STATUS:
            link.send(REPLY, args[0], core.status_parts())
        elif what == VEHICLE_STATUS:
            link.send(REPLY, args[0], core.vehicle_statuses(args[1]))
