"""The floor: scikit-learn logistic regression on the dynamics features only.

Features are the target's and the ego's [x, y, vx, vy] over the T frames (2 · T · 4 values,
Section III-F), standardised with the training mean and deviation; classes are balanced like
the neural models'. The fitted model is saved as JSON (no pickle).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphsim.runtime.common.configio import from_dict, to_dict
from graphsim.runtime.common.errors import GraphsimInputError, require_extra
from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.train.data.windows import WindowSet

LOGREG_FILE = "logreg.json"


def dynamics_features(windows: WindowSet) -> np.ndarray:
    """(W, 2 · T · 4) float64 concatenated, flattened pedestrian and ego dynamics."""
    w = len(windows)
    return np.concatenate([windows.ped_dynamics.reshape(w, -1), windows.ego_dynamics.reshape(w, -1)], axis=1).astype(
        np.float64
    )


@dataclass(frozen=True)
class LogisticModel:
    """A fitted logistic regression on standardised dynamics features.

    Attributes:
        coef: (F,) weights on the standardised features.
        intercept: Bias.
        mean: (F,) training mean of each feature.
        scale: (F,) training standard deviation (1 where constant).
        preprocess: The preprocessing config of the windows it was fitted on.
        threshold: Decision threshold on the probability.
    """

    coef: np.ndarray
    intercept: float
    mean: np.ndarray
    scale: np.ndarray
    preprocess: PreprocessConfig
    threshold: float = 0.5

    def logits(self, windows: WindowSet) -> np.ndarray:
        """(W,) pre-sigmoid scores."""
        x = (dynamics_features(windows) - self.mean) / self.scale
        if x.shape[1] != self.coef.shape[0]:
            raise GraphsimInputError(f"windows give {x.shape[1]} dynamics features, the model has {self.coef.shape[0]}")
        return x @ self.coef + self.intercept

    def predict_proba(self, windows: WindowSet) -> np.ndarray:
        """(W,) crossing probabilities."""
        return 1.0 / (1.0 + np.exp(-self.logits(windows)))

    def save(self, run_dir: Path) -> Path:
        """Write ``run_dir/logreg.json``."""
        path = run_dir / LOGREG_FILE
        path.write_text(
            json.dumps(
                {
                    "coef": self.coef.tolist(),
                    "intercept": self.intercept,
                    "mean": self.mean.tolist(),
                    "scale": self.scale.tolist(),
                    "preprocess": to_dict(self.preprocess),
                    "threshold": self.threshold,
                },
                indent=1,
            )
        )
        return path

    @classmethod
    def load(cls, run_dir: Path) -> LogisticModel:
        """Read ``run_dir/logreg.json``."""
        path = run_dir / LOGREG_FILE
        try:
            d = json.loads(path.read_text())
            return cls(
                coef=np.asarray(d["coef"], dtype=np.float64),
                intercept=float(d["intercept"]),
                mean=np.asarray(d["mean"], dtype=np.float64),
                scale=np.asarray(d["scale"], dtype=np.float64),
                preprocess=from_dict(PreprocessConfig, d["preprocess"]),
                threshold=float(d["threshold"]),
            )
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise GraphsimInputError(f"{path}: not a logistic regression run: {exc}") from exc


def fit_logreg(train: WindowSet, preprocess: PreprocessConfig, seed: int = 0, threshold: float = 0.5) -> LogisticModel:
    """Fit the floor on the training windows (balanced class weights, L2, lbfgs)."""
    require_extra("sklearn", "train")
    from sklearn.linear_model import LogisticRegression

    if len(np.unique(train.labels)) < 2:
        raise GraphsimInputError("logistic regression needs both classes in the training windows")
    x = dynamics_features(train)
    mean = x.mean(axis=0)
    scale = x.std(axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    clf = LogisticRegression(class_weight="balanced", max_iter=2000, random_state=seed)
    clf.fit((x - mean) / scale, train.labels.astype(np.int64))
    return LogisticModel(
        coef=clf.coef_[0].astype(np.float64),
        intercept=float(clf.intercept_[0]),
        mean=mean,
        scale=scale,
        preprocess=preprocess,
        threshold=threshold,
    )
