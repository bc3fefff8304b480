"""What the live stream counts and reports: :class:`Counters` (per vehicle and process-wide, the
JSON the status queryables answer) and :func:`status_line` (the periodic log line).
"""

from __future__ import annotations

from collections import deque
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

    def drop(self, reason: DropReason, error: str = "") -> None:
        """Count one dropped message."""
        self.dropped[reason] = self.dropped.get(reason, 0) + 1
        if error:
            self.last_error = f"{reason.value}: {error}"[:MAX_ERROR_CHARS]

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
