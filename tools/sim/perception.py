"""What one ego perceives: objects in range, with Gaussian position noise and track dropouts.

Both effects are named options of :class:`~graphsim.tools.sim.config.PerceptionConfig`
(default on); with both off the log holds the simulator's ground truth.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from graphsim.tools.sim.config import PerceptionConfig


class Perception:
    """Stateful per-ego perception (dropouts last several frames).

    Args:
        config: Perception parameters.
        rng: The ego's own generator (seeded per scene and ego, so logs are reproducible).
    """

    def __init__(self, config: PerceptionConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self._dropout_left: dict[str, int] = {}

    def in_range(self, ego_xy_m: np.ndarray, xy_m: np.ndarray) -> np.ndarray:
        """(N,) bool: objects within ``range_m`` of the ego's box centre.

        Args:
            ego_xy_m: (2,) ego box centre, m.
            xy_m: (N, 2) object box centres, m.
        """
        return np.hypot(xy_m[:, 0] - ego_xy_m[0], xy_m[:, 1] - ego_xy_m[1]) <= self.config.range_m

    def observe(self, track_ids: Sequence[str], xy_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply dropouts and noise to one frame's in-range objects.

        Args:
            track_ids: (N,) ids of the in-range objects, in a deterministic order.
            xy_m: (N, 2) their true box centres, m.

        Returns:
            ``(kept, observed_xy_m)``: (N,) bool, objects reported this frame, and (N, 2)
            reported positions (noisy where noise is on).
        """
        n = len(track_ids)
        kept = np.ones(n, dtype=bool)
        cfg = self.config
        if cfg.dropouts and n:
            starts = self._rng.random(n) < cfg.dropout_start_prob
            lengths = self._rng.integers(cfg.dropout_frames[0], cfg.dropout_frames[1] + 1, size=n)
            for i, tid in enumerate(track_ids):
                left = self._dropout_left.get(tid, 0)
                if left > 0:
                    kept[i] = False
                    self._dropout_left[tid] = left - 1
                elif starts[i]:
                    kept[i] = False
                    self._dropout_left[tid] = int(lengths[i]) - 1
            # forget finished dropouts so the state stays as small as the scene
            self._dropout_left = {k: v for k, v in self._dropout_left.items() if v > 0}
        observed = np.asarray(xy_m, dtype=np.float64)
        if cfg.position_noise and n:
            observed = observed + self._rng.normal(0.0, cfg.position_noise_std_m, size=(n, 2))
        return kept, observed
