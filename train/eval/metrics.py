"""Binary classification metrics as the paper's benchmark computes them, plus ROC-AUC.

The PedestrianActionBenchmark code rounds the probabilities and passes the hard labels to
scikit-learn's ``roc_auc_score`` too, so its "AUC" is the balanced accuracy
((recall + specificity) / 2). We report that number as ``auc_thresholded`` (what the
paper's tables call AUC) and the usual ROC-AUC on probabilities as ``roc_auc``, with average
precision (PR-AUC) and the expected calibration error beside them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError, require_extra
from graphsim.train.eval.calibration import expected_calibration_error

METRIC_NAMES = ("accuracy", "auc_thresholded", "roc_auc", "average_precision", "ece", "f1", "precision", "recall")


@dataclass(frozen=True)
class BinaryMetrics:
    """Metrics of one evaluation.

    Attributes:
        accuracy: Fraction of correct hard predictions.
        auc_thresholded: ``roc_auc_score`` on hard predictions = balanced accuracy (the paper's AUC).
        roc_auc: ``roc_auc_score`` on probabilities; NaN when only one class is present.
        average_precision: Area under the precision–recall curve (scikit-learn's average
            precision); reads across base rates, unlike ROC-AUC. NaN without positives.
        ece: Expected calibration error over 10 equal-width bins (``graphsim.train.eval.calibration``).
        f1: F1 of the positive (crossing) class.
        precision: Precision of the positive class (0 when nothing is predicted positive).
        recall: Recall of the positive class.
        num_samples: Number of windows evaluated.
        num_positive: Number of positive windows.
        threshold: Probability threshold of the hard predictions.
    """

    accuracy: float
    auc_thresholded: float
    roc_auc: float
    average_precision: float
    ece: float
    f1: float
    precision: float
    recall: float
    num_samples: int
    num_positive: int
    threshold: float

    def to_json_dict(self) -> dict[str, float | int | None]:
        """Plain values; NaN becomes ``None`` so the JSON stays standard."""
        out: dict[str, float | int | None] = {}
        for name, value in self.__dict__.items():
            out[name] = None if isinstance(value, float) and math.isnan(value) else value
        return out


def _check(labels: np.ndarray, probabilities: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    y = np.asarray(labels).astype(np.int64).ravel()
    p = np.asarray(probabilities, dtype=np.float64).ravel()
    if y.shape != p.shape:
        raise GraphsimInputError(f"labels {y.shape} and probabilities {p.shape} differ in shape")
    if y.size == 0:
        raise GraphsimInputError("cannot compute metrics on zero samples")
    if not np.isin(y, (0, 1)).all():
        raise GraphsimInputError("labels must be 0 or 1")
    if not np.isfinite(p).all() or (p < 0).any() or (p > 1).any():
        raise GraphsimInputError("probabilities must be finite and lie in [0, 1]")
    return y, p


def binary_metrics(labels: np.ndarray, probabilities: np.ndarray, threshold: float = 0.5) -> BinaryMetrics:
    """Compute every metric of :data:`METRIC_NAMES`.

    Args:
        labels: (S,) 0/1 ground truth.
        probabilities: (S,) predicted crossing probabilities in [0, 1].
        threshold: Hard prediction = probability >= threshold (0.5 = the benchmark's rounding,
            except that exactly 0.5 counts as positive here, as in the runtime).

    Returns:
        The metrics. With a single class present ``auc_thresholded`` and ``roc_auc`` are NaN.
    """
    require_extra("sklearn", "train")
    from sklearn import metrics as skm

    y, p = _check(labels, probabilities)
    hard = (p >= threshold).astype(np.int64)
    two_classes = np.unique(y).size == 2
    return BinaryMetrics(
        accuracy=float(skm.accuracy_score(y, hard)),
        auc_thresholded=float(skm.roc_auc_score(y, hard)) if two_classes else math.nan,
        roc_auc=float(skm.roc_auc_score(y, p)) if two_classes else math.nan,
        average_precision=float(skm.average_precision_score(y, p)) if y.any() else math.nan,
        ece=expected_calibration_error(y, p),
        f1=float(skm.f1_score(y, hard, zero_division=0)),
        precision=float(skm.precision_score(y, hard, zero_division=0)),
        recall=float(skm.recall_score(y, hard, zero_division=0)),
        num_samples=int(y.size),
        num_positive=int(y.sum()),
        threshold=float(threshold),
    )


def roc_curve(labels: np.ndarray, probabilities: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(false positive rate, true positive rate) of the ROC curve, for plots."""
    require_extra("sklearn", "train")
    from sklearn import metrics as skm

    y, p = _check(labels, probabilities)
    fpr, tpr, _ = skm.roc_curve(y, p)
    return fpr, tpr


def precision_recall_curve(labels: np.ndarray, probabilities: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(recall, precision) of the precision–recall curve, for plots."""
    require_extra("sklearn", "train")
    from sklearn import metrics as skm

    y, p = _check(labels, probabilities)
    precision, recall, _ = skm.precision_recall_curve(y, p)
    return recall, precision
