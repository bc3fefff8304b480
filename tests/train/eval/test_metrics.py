import math

import numpy as np
import pytest

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.train.eval.metrics import binary_metrics


def test_perfect_predictions():
    m = binary_metrics(np.array([0, 0, 1, 1]), np.array([0.1, 0.2, 0.8, 0.9]))
    assert (m.accuracy, m.auc_thresholded, m.roc_auc, m.f1, m.precision, m.recall) == (1, 1, 1, 1, 1, 1)
    assert m.num_samples == 4 and m.num_positive == 2


def test_hand_computed_case():
    # 2 positives, 6 negatives; predictions: TP=1, FN=1, FP=1, TN=5
    y = np.array([1, 1, 0, 0, 0, 0, 0, 0])
    p = np.array([0.9, 0.2, 0.7, 0.1, 0.1, 0.3, 0.4, 0.0])
    m = binary_metrics(y, p)
    assert m.accuracy == pytest.approx(6 / 8)
    assert m.precision == pytest.approx(0.5)
    assert m.recall == pytest.approx(0.5)
    assert m.f1 == pytest.approx(0.5)
    # the thresholded AUC is the balanced accuracy: (recall + specificity) / 2
    assert m.auc_thresholded == pytest.approx((0.5 + 5 / 6) / 2)
    # ROC-AUC on probabilities: pairs (pos, neg) ranked correctly; 0.9 beats all 6, 0.2 beats 0.1, 0.1, 0.0
    # and ties none -> (6 + 3) / 12
    assert m.roc_auc == pytest.approx(9 / 12)


def test_thresholded_auc_equals_balanced_accuracy_on_random_cases():
    from sklearn.metrics import balanced_accuracy_score

    rng = np.random.default_rng(3)
    for _ in range(20):
        y = rng.integers(0, 2, 50)
        y[:2] = (0, 1)
        p = rng.uniform(size=50)
        m = binary_metrics(y, p)
        assert m.auc_thresholded == pytest.approx(balanced_accuracy_score(y, p >= 0.5))


def test_threshold_is_inclusive_and_configurable():
    y = np.array([0, 1])
    assert binary_metrics(y, np.array([0.2, 0.5])).accuracy == 1.0
    assert binary_metrics(y, np.array([0.2, 0.5]), threshold=0.6).recall == 0.0


def test_single_class_gives_nan_aucs_and_null_json():
    m = binary_metrics(np.array([0, 0, 0]), np.array([0.1, 0.6, 0.2]))
    assert math.isnan(m.auc_thresholded) and math.isnan(m.roc_auc)
    assert m.precision == 0.0
    assert m.to_json_dict()["roc_auc"] is None


@pytest.mark.parametrize(
    ("labels", "probs"),
    [([0, 1], [0.5]), ([], []), ([0, 2], [0.1, 0.2]), ([0, 1], [0.1, 1.5]), ([0, 1], [0.1, float("nan")])],
)
def test_bad_input(labels, probs):
    with pytest.raises(GraphsimInputError):
        binary_metrics(np.array(labels), np.array(probs))
