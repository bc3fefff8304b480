"""Exponential moving average of the weights over the training steps (a named option, beyond the paper).

With ``tuned``'s 3 epochs at lr 1e-3 the kept last-epoch weights are one noisy Adam step of many:
seeds of one recipe differ by ≈ 0.01 ROC-AUC on unseen layouts and an ensemble of three gains on
every leave-one-family-out fold (docs/results.md). An average of the weights along the run's own
trajectory is the cheap form of that ensemble: one network, no inference cost. The run then keeps
the averaged network; calibration and the threshold are fitted on it.

The decay ramps up as in Polyak–Juditsky averaging with a warm-up, ``min(decay, (1 + t) / (10 + t))``
at 0-based step ``t``: the early averages follow the fast-moving weights, so the random initial
weights leave no trace (with a flat 0.999 they would still hold 6 % of the 3-epoch average).
The ramp reaches 0.999 only at step 8,990: a `tuned` run on the many-layout benchmark (3 epochs of
≈ 930 steps) ends inside it, so there ``ema_decay`` 0.999 and 0.9995 keep the same weights, and the
average is the ramp's own — step ``t`` weighted ∝ ≈ (10 + t)^8, the last ≈ 630 steps (0.7 epoch) 90 %
of it. ``ema_decay`` shapes longer runs only.
Every floating-point entry of the state is averaged — parameters and the batch norms' running
statistics alike, so each averaged layer sees statistics of the same part of the run; other
entries (counters) are copied.
"""

from __future__ import annotations

import enum

from graphsim.runtime.common.errors import require_extra

require_extra("torch", "train")
import torch  # noqa: E402


class WeightAveraging(enum.Enum):
    """Which weights a run keeps."""

    NONE = "none"  # the last step's weights (the paper)
    EMA = "ema"  # the exponential moving average of the weights over the steps


def ema_decay_at(decay: float, step: int) -> float:
    """The average's decay after 0-based optimisation ``step``: ``min(decay, (1 + step) / (10 + step))``."""
    return min(decay, (1.0 + step) / (10.0 + step))


@torch.no_grad()
def update_average_(averaged: torch.nn.Module, current: torch.nn.Module, decay: float) -> None:
    """In place: ``averaged ← decay · averaged + (1 − decay) · current`` over every floating state entry.

    ``torch.lerp`` returns ``current`` exactly at ``decay`` 0, so a zero-decay average is the plain run.
    Non-floating entries are copied from ``current``.
    """
    now = current.state_dict()
    for name, avg in averaged.state_dict().items():
        if avg.is_floating_point():
            avg.lerp_(now[name], 1.0 - decay)
        else:
            avg.copy_(now[name])
