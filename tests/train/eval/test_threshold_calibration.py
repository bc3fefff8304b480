import numpy as np
import pytest
from sklearn import metrics as skm

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.train.eval.calibration import expected_calibration_error, plot_reliability, reliability
from graphsim.train.eval.metrics import binary_metrics
from graphsim.train.eval.threshold import (
    ThresholdRule,
    choose_threshold,
    max_f1_threshold,
    min_precision_recall_threshold,
)


def _brute_force_best_f1(y, p):
    return max(skm.f1_score(y, p >= t, zero_division=0) for t in np.unique(p))


@pytest.mark.parametrize("seed", range(5))
def test_max_f1_threshold_reaches_the_best_f1_of_any_threshold(seed):
    rng = np.random.default_rng(seed)
    y = (rng.random(300) < 0.2).astype(int)
    p = np.clip(0.3 * y + rng.random(300) * 0.7, 0, 1).round(2)  # many ties
    t = max_f1_threshold(y, p)
    assert skm.f1_score(y, p >= t) == pytest.approx(_brute_force_best_f1(y, p))
    assert t in set(p.tolist())


def _brute_force_best_min_pr(y, p):
    return max(min(skm.precision_score(y, p >= t, zero_division=0), skm.recall_score(y, p >= t)) for t in np.unique(p))


@pytest.mark.parametrize("seed", range(5))
def test_min_precision_recall_threshold_reaches_the_best_balanced_point(seed):
    rng = np.random.default_rng(seed)
    y = (rng.random(300) < 0.2).astype(int)
    p = np.clip(0.3 * y + rng.random(300) * 0.7, 0, 1).round(2)
    t = min_precision_recall_threshold(y, p)
    best = min(skm.precision_score(y, p >= t), skm.recall_score(y, p >= t))
    assert best == pytest.approx(_brute_force_best_min_pr(y, p)) and t in set(p.tolist())


def test_threshold_rules():
    y, p = np.array([0, 0, 1, 1]), np.array([0.1, 0.2, 0.3, 0.9])
    assert choose_threshold(ThresholdRule.FIXED, 0.5, y, p) == 0.5
    assert choose_threshold(ThresholdRule.VAL_MAX_F1, 0.5, y, p) == pytest.approx(0.3)
    with pytest.raises(GraphsimInputError, match="positive"):
        max_f1_threshold(np.zeros(3), np.array([0.1, 0.2, 0.3]))
    with pytest.raises(GraphsimInputError, match="positive"):
        min_precision_recall_threshold(np.zeros(3), np.array([0.1, 0.2, 0.3]))


def test_the_rules_on_a_known_curve():
    # 10 positives. p >= 0.9: 5 TP of 5 (P 1, R 0.5); >= 0.7: 8 of 10 (P 0.8, R 0.8, F1 0.8);
    # >= 0.5: 10 of 13 (P 0.769, R 1, F1 0.870); >= 0.1: 10 of 100.
    y = np.r_[np.ones(5), np.ones(3), np.zeros(2), np.ones(2), np.zeros(1), np.zeros(87)].astype(int)
    p = np.r_[np.full(5, 0.9), np.full(5, 0.7), np.full(3, 0.5), np.full(87, 0.1)]
    assert max_f1_threshold(y, p) == 0.5  # F1 buys the last 2 positives with 1 more false alarm
    assert min_precision_recall_threshold(y, p) == 0.7  # the break-even point P = R = 0.8
    assert choose_threshold(ThresholdRule.VAL_MIN_PRECISION_RECALL, 0.5, y, p) == 0.7


def test_ece_is_zero_for_calibrated_bins_and_the_gap_otherwise():
    # bin [0.2, 0.3): mean p 0.25, rate 0.25; bin [0.8, 0.9): mean p 0.8, rate 0.25
    p = np.array([0.25] * 4 + [0.8] * 4)
    y = np.array([1, 0, 0, 0, 1, 0, 0, 0])
    rel = reliability(y, p, bins=10)
    assert rel.counts.sum() == 8 and rel.counts[2] == 4 and rel.counts[8] == 4
    assert expected_calibration_error(y, p) == pytest.approx(0.5 * 0 + 0.5 * 0.55)
    assert expected_calibration_error(np.array([1, 0]), np.array([1.0, 0.0])) == 0.0  # p = 1 lands in the last bin


def test_binary_metrics_report_average_precision_and_ece(tmp_path):
    rng = np.random.default_rng(0)
    y = (rng.random(200) < 0.3).astype(int)
    p = np.clip(0.4 * y + 0.6 * rng.random(200), 0, 1)
    m = binary_metrics(y, p, 0.5)
    assert m.average_precision == pytest.approx(skm.average_precision_score(y, p))
    assert m.ece == pytest.approx(expected_calibration_error(y, p))
    png = plot_reliability({"test": reliability(y, p)}, tmp_path / "r.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
