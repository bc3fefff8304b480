"""The decision threshold, chosen on validation windows by a stated rule.

A class-weighted loss makes 0.5 the point where both classes weigh the same in training, which
says nothing about precision or recall at another base rate. :class:`ThresholdRule` names how
the deployed threshold is chosen; it is chosen on the validation split only (never the test
split) and travels in the model's metadata with the rule's name.
"""

from __future__ import annotations

import enum

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError


class ThresholdRule(enum.Enum):
    """How ``crossing = probability >= threshold`` gets its threshold."""

    FIXED = "fixed"  # the train config's ``threshold`` (0.5: the benchmark's rounding)
    VAL_MAX_F1 = "val_max_f1"  # the probability that maximises F1 on the validation split


def max_f1_threshold(labels: np.ndarray, probabilities: np.ndarray) -> float:
    """The threshold of maximal F1 (ties: the highest such threshold).

    Candidate thresholds are the distinct probabilities: ``p >= t`` changes only there.

    Args:
        labels: (S,) 0/1 ground truth, with at least one positive.
        probabilities: (S,) predicted probabilities.

    Raises:
        GraphsimInputError: No positive label (F1 is undefined).
    """
    y = np.asarray(labels, dtype=np.float64).ravel()
    p = np.asarray(probabilities, dtype=np.float64).ravel()
    if y.shape != p.shape or y.size == 0:
        raise GraphsimInputError(f"labels {y.shape} and probabilities {p.shape} must be equal, non-empty")
    positives = y.sum()
    if positives == 0:
        raise GraphsimInputError("cannot choose a max-F1 threshold without positive windows")
    order = np.argsort(-p, kind="stable")
    ps, ys = p[order], y[order]
    last = np.r_[ps[1:] != ps[:-1], True]  # the last index of each run of equal probabilities
    tp = np.cumsum(ys)[last]
    predicted = (np.arange(1, p.size + 1))[last]
    f1 = 2 * tp / (predicted + positives)
    best = int(np.flatnonzero(f1 == f1.max())[0])  # the first = highest threshold among ties
    return float(ps[last][best])


def choose_threshold(rule: ThresholdRule, fixed: float, labels: np.ndarray, probabilities: np.ndarray) -> float:
    """The threshold ``rule`` gives on validation ``labels`` / ``probabilities``."""
    if rule is ThresholdRule.FIXED:
        return float(fixed)
    return max_f1_threshold(labels, probabilities)
