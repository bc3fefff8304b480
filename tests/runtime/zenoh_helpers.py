"""Loopback zenoh helpers for the stream and replay tests.

Every session listens / connects on tcp/127.0.0.1:<free port> with multicast and gossip
scouting off, so tests never talk to anything but themselves.
"""

import contextlib
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from graphsim.runtime.apps.stream import StreamServer
from graphsim.runtime.apps.stream_config import StreamConfig
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.io.zenoh_keys import (
    CROSSING,
    free_tcp_port,
    loopback_settings,
    open_session,
    query_status,
    vehicle_of,
)
from graphsim.runtime.proto import pb
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene, write_scene_log

__all__ = ["Collector", "free_tcp_port", "loopback_settings", "running_server", "status", "stream", "write_log"]


def write_log(
    path: Path, frames: int = 30, pedestrians: int = 4, objects: int = 12, with_map: bool = True, seed: int = 0
) -> Path:
    """A small synthetic graphsim log: the map (at the first frame's time) and ``frames`` tracks frames."""
    scene = list(synthetic_scene(pedestrians, objects, frames, seed=seed))
    return write_scene_log(path, grid_lane_map() if with_map else None, scene)


@contextlib.contextmanager
def running_server(
    predictor: Predictor, port: int, default_map: pb.LaneMap | None = None, **overrides: object
) -> Iterator[StreamServer]:
    """A :class:`StreamServer` listening on the loopback port, stopped on exit."""
    config = StreamConfig(zenoh=loopback_settings(port, listen=True), **overrides)
    server = StreamServer(config, predictor, default_map)
    server.start()
    try:
        yield server
    finally:
        server.stop()


@contextlib.contextmanager
def stream(
    predictor: Predictor, port: int, default_map: pb.LaneMap | None = None, **overrides: object
) -> Iterator[tuple[StreamServer, "Collector"]]:
    """A running server and a connected :class:`Collector` (whose session also publishes)."""
    with running_server(predictor, port, default_map, **overrides) as server:
        collector = Collector(port)
        try:
            yield server, collector
        finally:
            collector.close()


class Collector:
    """A client session subscribed to ``<prefix>/*/crossing``, collecting decoded answers per vehicle."""

    def __init__(self, port: int, prefix: str = "graphsim", connect_timeout_s: float = 30.0) -> None:
        self.prefix = prefix
        self.session = open_session(loopback_settings(port, listen=False))
        self.lock = threading.Lock()
        self.answers: dict[str, list[pb.CrossingPredictions]] = {}
        self.raw: dict[str, list[bytes]] = {}
        self.attachments: dict[str, list[bytes | None]] = {}
        self._sub = self.session.declare_subscriber(f"{prefix}/*/crossing", self._on)
        # The status reply travels the same link after the subscriber declaration, so once the
        # server answers it also routes its predictions here.
        if not wait_until(
            lambda: query_status(self.session, f"{prefix}/status", timeout_s=0.5) is not None,
            timeout_s=connect_timeout_s,
        ):
            self.close()
            raise AssertionError(f"no stream answered on {prefix}/status within {connect_timeout_s} s")

    def _on(self, sample) -> None:
        vehicle = vehicle_of(self.prefix, str(sample.key_expr), CROSSING)
        data = sample.payload.to_bytes()
        attachment = None if sample.attachment is None else sample.attachment.to_bytes()
        with self.lock:
            self.raw.setdefault(vehicle, []).append(data)
            self.attachments.setdefault(vehicle, []).append(attachment)
            self.answers.setdefault(vehicle, []).append(pb.CrossingPredictions.FromString(data))

    def count(self, vehicle: str) -> int:
        with self.lock:
            return len(self.answers.get(vehicle, []))

    def wait_for(self, vehicle: str, n: int, timeout_s: float = 20.0) -> list[pb.CrossingPredictions]:
        deadline = time.monotonic() + timeout_s
        while self.count(vehicle) < n and time.monotonic() < deadline:
            time.sleep(0.01)
        with self.lock:
            return list(self.answers.get(vehicle, []))

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


def status(session, key: str, timeout_s: float = 5.0) -> dict:
    """The JSON reply of a status queryable (fails the test if none)."""
    reply = query_status(session, key, timeout_s=timeout_s)
    assert reply is not None, f"no status reply on {key}"
    return reply


def wait_until(predicate, timeout_s: float = 20.0, poll_s: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()
