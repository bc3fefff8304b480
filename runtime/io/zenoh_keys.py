"""Zenoh session settings and the graphsim key layout, shared by the stream, replay and bench.

Key layout under a prefix (default ``graphsim``), one chunk per vehicle id::

    <prefix>/<vehicle>/tracks     TrackedObjects (raw protobuf bytes), in
    <prefix>/<vehicle>/map        LaneMap (raw protobuf bytes), in
    <prefix>/<vehicle>/crossing   CrossingPredictions (raw protobuf bytes), out
    <prefix>/<vehicle>/status     queryable: that vehicle's counters as JSON
    <prefix>/status               queryable: the whole process's counters as JSON

Also the loopback helpers of local runs (:func:`free_tcp_port`, :func:`loopback_settings`,
:func:`query_status`), used by the benchmarks and the tests.
"""

from __future__ import annotations

import enum
import json
import socket
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from graphsim.runtime.common.errors import GraphsimInputError

TRACKS = "tracks"
MAP = "map"
CROSSING = "crossing"
STATUS = "status"


class ZenohMode(enum.Enum):
    """Zenoh session mode: a peer talks to peers directly, a client only through a router."""

    PEER = "peer"
    CLIENT = "client"


@dataclass(frozen=True)
class ZenohSettings:
    """How to open the zenoh session.

    Attributes:
        mode: Peer (default) or client.
        connect: Endpoints to connect to, e.g. ``("tcp/127.0.0.1:7447",)``.
        listen: Endpoints to listen on.
        config_file: Optional zenoh JSON5 config file (TLS / mTLS, access control, ...); the
            fields above override its values only when set (non-empty / not ``None``), and the
            mode always.
        multicast_scouting: Discover peers by UDP multicast (224.0.0.224:7446). ``None``: off,
            unless the config file turns it on. Off by default so that nothing is announced
            on, or learnt from, the local network unless asked for.
        gossip_scouting: Learn peers from peers (zenoh's default).

    Without a config file, a peer with no ``listen`` endpoint listens on loopback only
    (:func:`make_config`'s ``default_listen``), not on zenoh's default of every interface.
    """

    mode: ZenohMode = ZenohMode.PEER
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None
    multicast_scouting: bool | None = None
    gossip_scouting: bool = True

    def __post_init__(self) -> None:
        for name in ("connect", "listen"):
            for endpoint in getattr(self, name):
                if "/" not in endpoint:
                    raise GraphsimInputError(
                        f"zenoh field '{name}': endpoint '{endpoint}' is not of the form <proto>/<address>"
                    )


def check_prefix(prefix: str) -> str:
    """Validate a key prefix (non-empty chunks, no wildcards) and return it."""
    chunks = prefix.split("/")
    if not prefix or any(not c or "*" in c or "$" in c or "?" in c or "#" in c for c in chunks):
        raise GraphsimInputError(f"key prefix '{prefix}' must be '/'-separated non-empty chunks without wildcards")
    return prefix


def check_vehicle(vehicle: str) -> str:
    """Validate a vehicle id (one key chunk) and return it."""
    if not vehicle or any(c in vehicle for c in "/*$?#"):
        raise GraphsimInputError(f"vehicle id '{vehicle}' must be one non-empty key chunk without '/' or wildcards")
    return vehicle


def vehicle_key(prefix: str, vehicle: str, leaf: str) -> str:
    """``<prefix>/<vehicle>/<leaf>``."""
    return f"{prefix}/{vehicle}/{leaf}"


def vehicle_of(prefix: str, key: str, leaf: str) -> str | None:
    """The vehicle chunk of ``<prefix>/<vehicle>/<leaf>``, or ``None`` if ``key`` is not of that form."""
    head, tail = f"{prefix}/", f"/{leaf}"
    if not (key.startswith(head) and key.endswith(tail)):
        return None
    vehicle = key[len(head) : len(key) - len(tail)]
    return vehicle if vehicle and "/" not in vehicle else None


# A peer without listen endpoints (and no config file) listens here: loopback, any free port.
LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"
# Where graphsim-stream listens, and graphsim replay connects, when given no endpoint or config file.
DEFAULT_STREAM_ENDPOINT = "tcp/127.0.0.1:7447"


def make_config(
    settings: ZenohSettings,
    default_listen: tuple[str, ...] = (LOOPBACK_ANY_PORT,),
    default_connect: tuple[str, ...] = (),
) -> zenoh.Config:
    """Build a ``zenoh.Config`` from the settings.

    Args:
        settings: The session settings.
        default_listen: Listen endpoints of a peer whose settings name none and have no config file.
        default_connect: Connect endpoints when the settings name none and have no config file.
    """
    if settings.config_file is not None:
        path = Path(settings.config_file)
        if not path.is_file():
            raise GraphsimInputError(f"{path}: zenoh config file not found")
        try:
            config = zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh raises its own ZError with the parse message
            raise GraphsimInputError(f"{path}: invalid zenoh config: {exc}") from exc
    else:
        config = zenoh.Config()
    config.insert_json5("mode", json.dumps(settings.mode.value))
    bare = settings.config_file is None
    connect = settings.connect or (default_connect if bare else ())
    listen = settings.listen or (default_listen if bare and settings.mode is ZenohMode.PEER else ())
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if settings.multicast_scouting is not None or bare:
        config.insert_json5("scouting/multicast/enabled", json.dumps(bool(settings.multicast_scouting)))
    if not settings.gossip_scouting:
        config.insert_json5("scouting/gossip/enabled", "false")
    return config


def open_session(
    settings: ZenohSettings,
    default_listen: tuple[str, ...] = (LOOPBACK_ANY_PORT,),
    default_connect: tuple[str, ...] = (),
) -> zenoh.Session:
    """Open a zenoh session (the defaults as in :func:`make_config`).

    Raises:
        GraphsimInputError: The config is invalid or an endpoint cannot be opened (e.g. the
            listen port is taken).
    """
    import zenoh

    config = make_config(settings, default_listen, default_connect)
    try:
        return zenoh.open(config)
    except Exception as exc:
        raise GraphsimInputError(f"cannot open zenoh session ({settings.mode.value}): {exc}") from exc


def wait_for_subscriber(publisher: zenoh.Publisher, timeout_s: float, poll_s: float = 0.01) -> bool:
    """Wait until a zenoh publisher has a matching subscriber; ``True`` if one appeared in time.

    Zenoh does not keep samples for late subscribers, so a publisher that starts before its
    subscriber is routed would lose its first messages (the map, for replay).
    """
    deadline = time.monotonic() + timeout_s
    while True:
        if publisher.matching_status.matching:
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(poll_s)


def declare_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher that never drops silently and does not wait for batching.

    ``BLOCK`` congestion control: when the network cannot keep up the sender waits instead of
    zenoh discarding the sample (the stream then counts ``queue_full`` upstream, visibly).
    ``express``: each sample is sent at once rather than batched, which is what a 10 Hz
    latency-bound stream wants.
    """
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK, express=True)


# Per-frame server timing a stream attaches to its answers when asked (``timing_attachment``):
# four CLOCK_MONOTONIC instants (int64 ns; one clock for every process on the host, so a
# publisher on the same machine can split its end-to-end latency) and the predictor's four
# stage times and the worker thread's CPU time over them (float64 ms).
_TIMING_FORMAT = struct.Struct("<4q5d")


@dataclass(frozen=True)
class ServerTiming:
    """Where one frame's time went inside ``graphsim-stream`` (the zenoh attachment of its answer).

    Attributes:
        received_ns: Sample arrival in the zenoh callback, ``time.monotonic_ns()``.
        dequeued_ns: The worker took it off the queue.
        computed_ns: The predictor returned the serialised answer.
        published_ns: Just before the answer's ``put``.
        decode_ms: Predictor stage times of the frame, ms (see ``StageTimes``).
        preprocess_ms: As above.
        inference_ms: As above.
        encode_ms: As above.
        compute_cpu_ms: CPU time of the worker thread from dequeue to computed, ms; well
            below ``computed_ns - dequeued_ns`` means the thread waited (preempted, GIL).
    """

    received_ns: int
    dequeued_ns: int
    computed_ns: int
    published_ns: int
    decode_ms: float
    preprocess_ms: float
    inference_ms: float
    encode_ms: float
    compute_cpu_ms: float

    def __post_init__(self) -> None:
        if not self.received_ns <= self.dequeued_ns <= self.computed_ns <= self.published_ns:
            raise GraphsimInputError(f"server timing instants out of order: {self}")

    def to_bytes(self) -> bytes:
        """The attachment bytes (little-endian, 72 bytes)."""
        return _TIMING_FORMAT.pack(
            self.received_ns,
            self.dequeued_ns,
            self.computed_ns,
            self.published_ns,
            self.decode_ms,
            self.preprocess_ms,
            self.inference_ms,
            self.encode_ms,
            self.compute_cpu_ms,
        )

    @classmethod
    def from_bytes(cls, data: bytes) -> ServerTiming:
        """Parse an attachment written by :meth:`to_bytes`.

        Raises:
            GraphsimInputError: Not 72 bytes, or instants out of order.
        """
        if len(data) != _TIMING_FORMAT.size:
            raise GraphsimInputError(f"server timing attachment must be {_TIMING_FORMAT.size} bytes, got {len(data)}")
        return cls(*_TIMING_FORMAT.unpack(data))


# Loopback helpers for local runs (benchmarks, tests): peers on 127.0.0.1, scouting off.


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def loopback_settings(port: int, *, listen: bool) -> ZenohSettings:
    """Peer settings on ``tcp/127.0.0.1:<port>`` with multicast and gossip scouting off."""
    endpoint = (f"tcp/127.0.0.1:{port}",)
    return ZenohSettings(
        listen=endpoint if listen else (),
        connect=() if listen else endpoint,
        multicast_scouting=False,
        gossip_scouting=False,
    )


def query_status(session: Any, key: str, timeout_s: float = 2.0) -> dict[str, Any] | None:
    """The JSON reply of a status queryable, ``None`` if nothing answered."""
    for reply in session.get(key, timeout=timeout_s):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    return None
