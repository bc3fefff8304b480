"""``graphsim replay``: publish a log's map and tracks over zenoh, so any log drives the stream.

The payloads are the log's raw protobuf bytes (never re-encoded), on
``<prefix>/<vehicle>/map`` (the log's first map, published first) and
``<prefix>/<vehicle>/tracks`` (every message of the tracks channel, in log-time order), paced by
the recorded log times divided by ``speed``.

Zenoh keeps nothing for late subscribers, so replay first waits (up to
``wait_subscriber_s``) until a subscriber matches the tracks key; without one it still
publishes but warns, since the messages go nowhere. While it runs it also answers queries on
``<prefix>/<vehicle>/map`` with the map, so a stream that (re)starts mid-replay gets it.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.mcap_log import MAP_SCHEMA, TOPIC_MAP, TOPIC_TRACKS, TRACKS_SCHEMA, iter_raw
from graphsim.runtime.io.zenoh_keys import (
    DEFAULT_STREAM_ENDPOINT,
    MAP,
    TRACKS,
    ZenohSettings,
    check_prefix,
    check_vehicle,
    declare_publisher,
    open_session,
    vehicle_key,
    wait_for_subscriber,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReplayConfig:
    """Settings of :func:`replay`.

    Attributes:
        vehicle: Vehicle id, one key chunk.
        prefix: Key prefix.
        speed: Playback rate relative to the recording (2.0: twice as fast).
        zenoh: How to open the zenoh session.
        tracks_topic: The log's tracks channel.
        map_topic: The log's map channel (no map published if the log has none).
        wait_subscriber_s: How long to wait for a subscriber before publishing.
    """

    vehicle: str
    prefix: str = "graphsim"
    speed: float = 1.0
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    tracks_topic: str = TOPIC_TRACKS
    map_topic: str = TOPIC_MAP
    wait_subscriber_s: float = 10.0

    def __post_init__(self) -> None:
        check_vehicle(self.vehicle)
        check_prefix(self.prefix)
        if not self.speed > 0:
            raise GraphsimInputError(f"replay field 'speed' must be > 0, got {self.speed}")
        if self.wait_subscriber_s < 0:
            raise GraphsimInputError(f"replay field 'wait_subscriber_s' must be >= 0, got {self.wait_subscriber_s}")


@dataclass(frozen=True)
class ReplaySummary:
    """What one replay published.

    Attributes:
        frames: Tracks messages published.
        map_published: Whether a map was published.
        log_span_s: Log time from the first to the last tracks message, s.
        wall_s: Wall time from the first to the last tracks message, s.
        subscriber_matched: Whether a subscriber was matched before publishing.
    """

    frames: int
    map_published: bool
    log_span_s: float
    wall_s: float
    subscriber_matched: bool


def count_messages(path: Path, topic: str) -> int | None:
    """Messages on ``topic`` per the log's summary, ``None`` if it has no statistics."""
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except (McapError, EOFError, ValueError, KeyError, OSError):
        return None
    if summary is None or summary.statistics is None:
        return None
    ids = [cid for cid, ch in summary.channels.items() if ch.topic == topic]
    return sum(summary.statistics.channel_message_counts.get(cid, 0) for cid in ids)


def replay(
    path: str | Path,
    config: ReplayConfig,
    stop: threading.Event | None = None,
    on_frame: Callable[[int], None] | None = None,
) -> ReplaySummary:
    """Publish a log's map, then its tracks at the recorded rate times ``config.speed``.

    Args:
        path: The ``.mcap`` log.
        config: Replay settings.
        stop: Set it to end the replay early (the summary then counts what was published).
        on_frame: Called with the running frame count after each published frame (progress).

    The log is read once before the zenoh session opens, so a corrupt one fails at once (not after
    the wait for a subscriber).

    Raises:
        GraphsimInputError: The log is unreadable or corrupt, or the zenoh session cannot open.
    """
    path = Path(path)
    if not path.is_file():
        raise GraphsimInputError(f"{path}: log not found")
    map_bytes = next((data for _, data in iter_raw(path, config.map_topic, MAP_SCHEMA)), None)
    for _ in iter_raw(path, config.tracks_topic, TRACKS_SCHEMA):  # a corrupt log fails now, not after the wait
        pass
    session = open_session(config.zenoh, default_connect=(DEFAULT_STREAM_ENDPOINT,))
    try:
        tracks_pub = declare_publisher(session, vehicle_key(config.prefix, config.vehicle, TRACKS))
        map_pub = declare_publisher(session, vehicle_key(config.prefix, config.vehicle, MAP))
        matched = wait_for_subscriber(tracks_pub, config.wait_subscriber_s)
        if matched and map_bytes is not None:
            # The map subscriber is declared with the tracks one, but routed independently.
            wait_for_subscriber(map_pub, config.wait_subscriber_s)
        if not matched:
            log.warning(
                "no subscriber on %s after %.1f s; publishing anyway",
                vehicle_key(config.prefix, config.vehicle, TRACKS),
                config.wait_subscriber_s,
            )
        if map_bytes is not None:
            map_key = vehicle_key(config.prefix, config.vehicle, MAP)
            # Answer map queries too: a stream (re)started mid-replay asks for the map it missed.
            map_queryable = session.declare_queryable(map_key, lambda query: query.reply(map_key, map_bytes))
            map_pub.put(map_bytes)
        frames = 0
        first_log_ns = last_log_ns = 0
        start_s = end_s = time.perf_counter()
        for log_time_ns, data in iter_raw(path, config.tracks_topic, TRACKS_SCHEMA):
            if stop is not None and stop.is_set():
                break
            if frames == 0:
                first_log_ns = log_time_ns
                start_s = time.perf_counter()
            due_s = start_s + (log_time_ns - first_log_ns) / 1e9 / config.speed
            delay_s = due_s - time.perf_counter()
            if delay_s > 0:
                if stop is None:
                    time.sleep(delay_s)
                elif stop.wait(delay_s):
                    break
            tracks_pub.put(data)
            end_s = time.perf_counter()
            last_log_ns = log_time_ns
            frames += 1
            if on_frame is not None:
                on_frame(frames)
        tracks_pub.undeclare()
        map_pub.undeclare()
        if map_bytes is not None:
            map_queryable.undeclare()
    finally:
        session.close()
    return ReplaySummary(
        frames=frames,
        map_published=map_bytes is not None,
        log_span_s=(last_log_ns - first_log_ns) / 1e9,
        wall_s=end_s - start_s,
        subscriber_matched=matched,
    )
