"""Per-frame stage timings of the runtime and their percentiles.

Shared by the predictor (which measures), ``graphsim annotate`` and ``graphsim-stream``
(which summarise) and ``graphsim bench`` (which reports).
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass

import numpy as np

STAGES = ("decode", "preprocess", "inference", "encode")


@dataclass(frozen=True)
class StageTimes:
    """Wall time of one frame through the runtime, ms.

    Attributes:
        decode_ms: Protobuf parse (when given bytes), validation and track-history update.
        preprocess_ms: Resampling onto the model grid, window assembly and graph preprocessing.
        inference_ms: The onnxruntime session run (0 when no pedestrian had a full window).
        encode_ms: Building the ``CrossingPredictions`` message (and serialising it when asked).
    """

    decode_ms: float = 0.0
    preprocess_ms: float = 0.0
    inference_ms: float = 0.0
    encode_ms: float = 0.0

    @property
    def total_ms(self) -> float:
        """Sum of the four stages, ms."""
        return self.decode_ms + self.preprocess_ms + self.inference_ms + self.encode_ms


@dataclass(frozen=True)
class Percentiles:
    """Median and 99th percentile of a latency sample, ms."""

    median: float
    p99: float

    def to_dict(self) -> dict[str, float]:
        """``{"median": .., "p99": ..}``."""
        return {"median": self.median, "p99": self.p99}


def percentiles(samples_ms: np.ndarray | list[float]) -> Percentiles:
    """Median and p99 of a sample (NaN for an empty sample)."""
    arr = np.asarray(samples_ms, dtype=np.float64)
    if arr.size == 0:
        return Percentiles(float("nan"), float("nan"))
    return Percentiles(float(np.median(arr)), float(np.percentile(arr, 99)))


class TimingStats:
    """Accumulates :class:`StageTimes`; memory is 40 bytes per frame.

    Use one instance per log or stream; merge with :meth:`extend` across processes.
    """

    def __init__(self) -> None:
        self._samples: dict[str, array] = {name: array("d") for name in (*STAGES, "total")}

    def add(self, times: StageTimes) -> None:
        """Record one frame."""
        for name in STAGES:
            self._samples[name].append(getattr(times, f"{name}_ms"))
        self._samples["total"].append(times.total_ms)

    def extend(self, other: TimingStats) -> None:
        """Append another instance's samples."""
        for name, values in other._samples.items():
            self._samples[name].extend(values)

    def __len__(self) -> int:
        return len(self._samples["total"])

    def samples_ms(self, stage: str) -> np.ndarray:
        """All samples of a stage (one of :data:`STAGES` or ``"total"``), ms."""
        return np.frombuffer(self._samples[stage], dtype=np.float64).copy()

    def summary(self) -> dict[str, dict[str, float]]:
        """``{"<stage>_ms": {"median": .., "p99": ..}}`` for every stage and the total."""
        return {f"{name}_ms": percentiles(self.samples_ms(name)).to_dict() for name in (*STAGES, "total")}
