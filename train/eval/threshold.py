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
    # the probability that maximises min(precision, recall) on the validation split: the balanced
    # operating point (precision = recall where the two curves cross)
    VAL_MIN_PRECISION_RECALL = "val_min_precision_recall"


def _sweep(labels: np.ndarray, probabilities: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(candidate thresholds descending, true positives, predicted positives, positives) of ``p >= t``
    at every distinct probability t (``p >= t`` changes only there).

    Raises:
        GraphsimInputError: Shapes differ, empty, or no positive label.
    """
    y = np.asarray(labels, dtype=np.float64).ravel()
    p = np.asarray(probabilities, dtype=np.float64).ravel()
    if y.shape != p.shape or y.size == 0:
        raise GraphsimInputError(f"labels {y.shape} and probabilities {p.shape} must be equal, non-empty")
    positives = float(y.sum())
    if positives == 0:
        raise GraphsimInputError("cannot choose a validation threshold without positive windows")
    order = np.argsort(-p, kind="stable")
    ps, ys = p[order], y[order]
    last = np.r_[ps[1:] != ps[:-1], True]  # the last index of each run of equal probabilities
    return ps[last], np.cumsum(ys)[last], np.arange(1, p.size + 1)[last], positives


def _highest_best(thresholds: np.ndarray, score: np.ndarray) -> float:
    """The highest threshold among those of maximal ``score`` (thresholds descending)."""
    return float(thresholds[int(np.flatnonzero(score == score.max())[0])])


def max_f1_threshold(labels: np.ndarray, probabilities: np.ndarray) -> float:
    """The threshold of maximal F1 (ties: the highest such threshold).

    Args:
        labels: (S,) 0/1 ground truth, with at least one positive.
        probabilities: (S,) predicted probabilities.

    Raises:
        GraphsimInputError: No positive label (F1 is undefined).
    """
    thresholds, tp, predicted, positives = _sweep(labels, probabilities)
    return _highest_best(thresholds, 2 * tp / (predicted + positives))


def min_precision_recall_threshold(labels: np.ndarray, probabilities: np.ndarray) -> float:
    """The threshold maximising min(precision, recall) (ties: the highest such threshold).

    Recall falls and precision mostly rises with the threshold, so the maximum of the smaller one
    lies where the two cross: the break-even point, without interpolating between thresholds.

    Args:
        labels: (S,) 0/1 ground truth, with at least one positive.
        probabilities: (S,) predicted probabilities.

    Raises:
        GraphsimInputError: No positive label.
    """
    thresholds, tp, predicted, positives = _sweep(labels, probabilities)
    return _highest_best(thresholds, np.minimum(tp / predicted, tp / positives))


def choose_threshold(rule: ThresholdRule, fixed: float, labels: np.ndarray, probabilities: np.ndarray) -> float:
    """The threshold ``rule`` gives on validation ``labels`` / ``probabilities``."""
    if rule is ThresholdRule.FIXED:
        return float(fixed)
    if rule is ThresholdRule.VAL_MIN_PRECISION_RECALL:
        return min_precision_recall_threshold(labels, probabilities)
    return max_f1_threshold(labels, probabilities)
