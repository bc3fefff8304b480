"""The paper's window-sampling protocol (PedestrianActionBenchmark / SF-GRU).

For each labelled pedestrian, the *event* frame is the first crossing frame (crossing
pedestrians) or the last frame in the ego's front view (the others). Observation windows of
T frames end 1–2 s (10–20 frames at 10 Hz) before the event, stepped by
``int((1 - overlap) × T)`` frames (50 % overlap, T = 5 ⇒ 2). Every window of a crossing
pedestrian is positive. Used by the simulator's manifest, the converters and the trainer, so
counts agree everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.proto import pb


@dataclass(frozen=True)
class ProtocolConfig:
    """Window sampling parameters (defaults: the paper's protocol at 10 Hz).

    Attributes:
        window_frames: T, observed frames per window.
        tte_min_frames: Smallest time to event of a window's last frame, frames.
        tte_max_frames: Largest time to event, frames.
        overlap: Overlap of consecutive windows in [0, 1).
    """

    window_frames: int = 5
    tte_min_frames: int = 10
    tte_max_frames: int = 20
    overlap: float = 0.5

    def __post_init__(self) -> None:
        if self.window_frames < 1 or not 0 <= self.tte_min_frames <= self.tte_max_frames:
            raise GraphsimInputError(f"invalid protocol: {self}")
        if not 0.0 <= self.overlap < 1.0:
            raise GraphsimInputError(f"protocol overlap must lie in [0, 1), got {self.overlap}")

    @property
    def step_frames(self) -> int:
        """Stride between windows, as the benchmark computes it (at least 1)."""
        return max(1, int((1.0 - self.overlap) * self.window_frames))


@dataclass(frozen=True)
class WindowSpec:
    """One sampled window of one pedestrian.

    Attributes:
        track_id: The target pedestrian.
        end_index: Index of the window's last frame in the log's frame sequence.
        crossing: The label (every window of a crossing pedestrian is positive).
        tte_frames: Frames from the window's last frame to the event.
    """

    track_id: str
    end_index: int
    crossing: bool
    tte_frames: int


def event_timestamp_ns(label: pb.PedestrianLabel) -> int:
    """The protocol's event time of a pedestrian, or 0 when it has none."""
    if label.crossing:
        return int(label.crossing_start_ns)
    return int(label.front_view_end_ns)


def sample_windows(
    frame_timestamps_ns: np.ndarray,
    present: np.ndarray,
    label: pb.PedestrianLabel,
    config: ProtocolConfig | None = None,
) -> list[WindowSpec]:
    """Sample the protocol's windows of one pedestrian.

    Args:
        frame_timestamps_ns: (F,) int64 strictly increasing timestamps of the log's frames.
        present: (F,) bool, whether the pedestrian is observed in each frame.
        label: The pedestrian's label.
        config: Protocol parameters.

    Returns:
        Windows whose T frames all observe the pedestrian, ordered by ``end_index``.
        Empty when the pedestrian has no event (never in front view, or a crossing start
        that was not seen).
    """
    config = config or ProtocolConfig()
    event_ns = event_timestamp_ns(label)
    if event_ns == 0 or len(frame_timestamps_ns) == 0:
        return []
    # the event frame: the last frame at or before the event time
    event_index = int(np.searchsorted(frame_timestamps_ns, event_ns, side="right")) - 1
    if event_index < 0:
        return []
    # cumulative presence makes "observed in all T frames" an O(1) test per window
    cum = np.concatenate([[0], np.cumsum(present.astype(np.int64))])
    t = config.window_frames
    windows = []
    for tte in range(config.tte_max_frames, config.tte_min_frames - 1, -config.step_frames):
        end = event_index - tte
        start = end - t + 1
        if start < 0:
            continue
        if cum[end + 1] - cum[start] == t:
            windows.append(WindowSpec(label.track_id, end, bool(label.crossing), tte))
    return windows
