"""What the live stream counts and reports: :class:`Counters` (per vehicle and process-wide, the
JSON the status queryables answer), :class:`StatusParts` and :func:`process_status` (the process
status, from one compute tier or the sum of several worker processes') and :func:`status_line`
(the periodic log line).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from graphsim.runtime.common.timing import STAGES, StageTimes, percentiles
from graphsim.runtime.inference.state import DropReason

MAX_ERROR_CHARS = 500  # last_error is a hint for operators; a hostile payload must not bloat it


class Counters:
    """Message counters and recent latencies of one vehicle or of the whole process."""

    def __init__(self, latency_samples: int) -> None:
        self.frames_received = 0
        self.maps_received = 0
        self.predictions_published = 0
        self.frames_without_map = 0
        self.restarts = 0
        self.stale = 0
        self.expired = 0
        self.map_changes = 0
        self.maps_superseded = 0
        self.dropped: dict[DropReason, int] = {}
        self.latency_ms: deque[float] = deque(maxlen=latency_samples)
        self.stage_ms: dict[str, deque[float]] = {name: deque(maxlen=latency_samples) for name in STAGES}
        self.last_error = ""
        self.last_error_ns = 0  # time.monotonic_ns() of last_error: the newest wins when counters are merged

    def drop(self, reason: DropReason, error: str = "") -> None:
        """Count one dropped message."""
        self.dropped[reason] = self.dropped.get(reason, 0) + 1
        if error:
            self.last_error = f"{reason.value}: {error}"[:MAX_ERROR_CHARS]
            self.last_error_ns = time.monotonic_ns()

    def copy(self) -> Counters:
        """An independent copy (for a snapshot taken under the owner's lock)."""
        out = Counters(self.latency_ms.maxlen or 1)
        out.__dict__.update(self.__dict__)
        out.dropped = dict(self.dropped)
        out.latency_ms = deque(self.latency_ms, maxlen=self.latency_ms.maxlen)
        out.stage_ms = {name: deque(q, maxlen=q.maxlen) for name, q in self.stage_ms.items()}
        return out

    @classmethod
    def merged(cls, parts: Sequence[Counters], latency_samples: int) -> Counters:
        """The sum of several processes' counters: counts added, latency samples pooled (the
        percentiles are then over all of them, up to ``latency_samples`` of each part's newest)."""
        out = cls(latency_samples * max(1, len(parts)))
        for c in parts:
            for name in _COUNTS:
                setattr(out, name, getattr(out, name) + getattr(c, name))
            for reason, n in c.dropped.items():
                out.dropped[reason] = out.dropped.get(reason, 0) + n
            out.latency_ms.extend(c.latency_ms)
            for name in STAGES:
                out.stage_ms[name].extend(c.stage_ms[name])
            if c.last_error and c.last_error_ns >= out.last_error_ns:
                out.last_error, out.last_error_ns = c.last_error, c.last_error_ns
        return out

    def record(self, latency_ms: float, times: StageTimes) -> None:
        """Count one published prediction and its latency (arrival to publish) and stage times."""
        self.predictions_published += 1
        self.latency_ms.append(latency_ms)
        for name in STAGES:
            self.stage_ms[name].append(getattr(times, f"{name}_ms"))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready counters; latency percentiles are ``null`` before the first prediction."""
        return {
            "frames_received": self.frames_received,
            "maps_received": self.maps_received,
            "predictions_published": self.predictions_published,
            "frames_without_map": self.frames_without_map,
            "restarts": self.restarts,
            "stale": self.stale,
            "expired": self.expired,
            "map_changes": self.map_changes,
            "maps_superseded": self.maps_superseded,
            "dropped": {r.value: n for r, n in sorted(self.dropped.items(), key=lambda kv: kv[0].value)},
            "dropped_total": sum(self.dropped.values()),
            "latency_ms": _percentiles(self.latency_ms),
            "stage_ms": {name: _percentiles(samples) for name, samples in self.stage_ms.items()},
            "last_error": self.last_error,
        }


_COUNTS = (
    "frames_received",
    "maps_received",
    "predictions_published",
    "frames_without_map",
    "restarts",
    "stale",
    "expired",
    "map_changes",
    "maps_superseded",
)


@dataclass(frozen=True)
class StatusParts:
    """What one compute tier (the in-process one or a worker process) adds to the process status.

    Attributes:
        totals: Its process-wide counters (a copy).
        vehicle_ids: The vehicles it holds.
        new_vehicles: How many of them sent one message so far.
        tracks: Tracks held over its vehicles.
        evicted_vehicles: Vehicles forgotten for being idle.
        evicted_new_vehicles: One-message vehicles forgotten to make room for a newcomer.
        queue_depth: Messages waiting for its rounds.
        queued_bytes: Their payload bytes.
    """

    totals: Counters
    vehicle_ids: tuple[str, ...]
    new_vehicles: int
    tracks: int
    evicted_vehicles: int
    evicted_new_vehicles: int
    queue_depth: int
    queued_bytes: int


def process_status(parts: Sequence[StatusParts], latency_samples: int, **fields: Any) -> dict[str, Any]:
    """The process status (what ``<prefix>/status`` replies): the parts' counters summed, their
    vehicles listed, plus ``fields`` (prefix, model, uptime, queue size, workers, ...)."""
    totals = parts[0].totals if len(parts) == 1 else Counters.merged([p.totals for p in parts], latency_samples)
    out = totals.to_dict()
    ids = sorted(v for p in parts for v in p.vehicle_ids)
    out.update(
        vehicles=len(ids),
        vehicle_ids=ids,
        new_vehicles=sum(p.new_vehicles for p in parts),
        tracks=sum(p.tracks for p in parts),
        evicted_vehicles=sum(p.evicted_vehicles for p in parts),
        evicted_new_vehicles=sum(p.evicted_new_vehicles for p in parts),
        queue_depth=sum(p.queue_depth for p in parts),
        queued_bytes=sum(p.queued_bytes for p in parts),
    )
    out.update(fields)
    return out


def _percentiles(samples_ms: deque[float]) -> dict[str, float | int | None]:
    """``{"p50", "p99", "samples"}`` of recent latencies, ms; ``None`` percentiles when empty (JSON null)."""
    if not samples_ms:
        return {"p50": None, "p99": None, "samples": 0}
    pct = percentiles(np.asarray(samples_ms, dtype=np.float64))
    return {"p50": pct.median, "p99": pct.p99, "samples": len(samples_ms)}


def status_line(status: dict[str, Any]) -> str:
    """One human-readable line of a process status."""
    lat = status["latency_ms"]
    p50 = "-" if lat["p50"] is None else f"{lat['p50']:.2f}"
    p99 = "-" if lat["p99"] is None else f"{lat['p99']:.2f}"
    return (
        f"vehicles={status['vehicles']} tracks={status['tracks']} frames={status['frames_received']} "
        f"published={status['predictions_published']} dropped={status['dropped_total']} "
        f"latency_ms p50={p50} p99={p99} queue={status['queue_depth']}/{status['queue_size']}"
    )
