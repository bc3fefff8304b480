"""Post-hoc calibration of a trained model's logit, fitted on the validation split.

The class-weighted loss (``TrainConfig.class_weighting``) trains the logit of a balanced base
rate: with the balanced weights S / (2 · S_c) the optimum logit is the true one plus
log(S_neg / S_pos) (≈ +1.6 at 17 % positives), so the probabilities are too high everywhere and
their spread depends on the seed. A calibration is a monotone map of the logit z,

    p = sigmoid(scale · z + bias),

fitted by maximum likelihood (unweighted binary cross-entropy) on validation windows, which
have the training split's base rate. ``temperature`` fits ``scale`` alone (bias 0: it cannot
undo the weighting's shift); ``logistic`` (Platt scaling) fits both. Both keep the ranking of
windows (scale > 0), so ROC-AUC and PR-AUC do not change; thresholds, ECE and NLL do.

At another base rate π' (a deployment with fewer crossings) with the same class-conditional
inputs, the calibrated logit is off by the prior shift logit(π') − logit(π) (π: the base rate
the calibration was fitted at, stored as ``positive_rate``): the probabilities are calibrated for
the training distribution, not for every deployment.

The map is folded into the exported ONNX graph (``graphsim.export.onnx_export``), so the runtime
reads calibrated probabilities without knowing about calibration.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError

# Newton on a convex 1- or 2-parameter NLL converges in < 10 steps on real data; the cap guards
# against a validation split the model separates perfectly (the scale would grow without bound).
MAX_NEWTON_STEPS = 100
# Ridge on (scale − 1, bias), per window, so a separable validation split still gives a finite map.
RIDGE = 1e-6
GRADIENT_TOL = 1e-10


class Calibration(enum.Enum):
    """How ``TrainConfig.calibration`` maps the logit to the deployed probability."""

    NONE = "none"  # the network's sigmoid as trained (the paper)
    TEMPERATURE = "temperature"  # sigmoid(scale · z): one parameter, fitted on validation
    LOGISTIC = "logistic"  # Platt scaling, sigmoid(scale · z + bias), fitted on validation


@dataclass(frozen=True)
class LogitCalibration:
    """A fitted calibration ``p = sigmoid(scale · z + bias)`` of the logit ``z``.

    Attributes:
        method: Which family it was fitted in.
        scale: Multiplies the logit (> 0, so the ranking of windows is kept).
        bias: Added to the scaled logit (0 for ``none`` and ``temperature``).
        windows: Validation windows it was fitted on (0 for ``none``).
        positive_rate: Their positive fraction, the base rate it is calibrated for (NaN for ``none``).
    """

    method: Calibration = Calibration.NONE
    scale: float = 1.0
    bias: float = 0.0
    windows: int = 0
    positive_rate: float = math.nan

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scale) and math.isfinite(self.bias)) or self.scale <= 0:
            raise GraphsimInputError(f"calibration needs a finite scale > 0 and a finite bias, got {self}")
        if self.method is Calibration.NONE and (self.scale != 1.0 or self.bias != 0.0):
            raise GraphsimInputError(f"calibration 'none' must have scale 1 and bias 0, got {self}")
        if self.method is Calibration.TEMPERATURE and self.bias != 0.0:
            raise GraphsimInputError(f"calibration 'temperature' has no bias, got {self.bias}")
        if self.windows < 0:
            raise GraphsimInputError(f"calibration windows must be >= 0, got {self.windows}")

    @property
    def is_identity(self) -> bool:
        """True when the map changes nothing."""
        return self.scale == 1.0 and self.bias == 0.0

    def logits(self, logits: np.ndarray) -> np.ndarray:
        """(S,) calibrated logits scale · z + bias (float64)."""
        return self.scale * np.asarray(logits, dtype=np.float64) + self.bias

    def probabilities(self, logits: np.ndarray) -> np.ndarray:
        """(S,) calibrated probabilities of the logits ``logits`` (float64)."""
        return sigmoid(self.logits(logits))

    def to_json_dict(self) -> dict[str, Any]:
        """Plain values (checkpoint and ONNX metadata); NaN becomes None."""
        rate = None if math.isnan(self.positive_rate) else float(self.positive_rate)
        return {
            "method": self.method.value,
            "scale": float(self.scale),
            "bias": float(self.bias),
            "windows": int(self.windows),
            "positive_rate": rate,
        }

    @classmethod
    def from_json_dict(cls, value: Any, source: str) -> LogitCalibration:
        """Parse :meth:`to_json_dict`'s output.

        Raises:
            GraphsimInputError: Not a mapping, unknown or missing keys, bad values; names ``source``.
        """
        keys = {"method", "scale", "bias", "windows", "positive_rate"}
        if not isinstance(value, dict) or set(value) != keys:
            raise GraphsimInputError(f"{source}: calibration must be a mapping with keys {sorted(keys)}, got {value!r}")
        try:
            rate = value["positive_rate"]
            return cls(
                method=Calibration(value["method"]),
                scale=float(value["scale"]),
                bias=float(value["bias"]),
                windows=int(value["windows"]),
                positive_rate=math.nan if rate is None else float(rate),
            )
        except (TypeError, ValueError) as exc:
            raise GraphsimInputError(f"{source}: malformed calibration {value!r}: {exc}") from exc


def sigmoid(z: np.ndarray) -> np.ndarray:
    """The logistic function without overflow warnings (float64)."""
    return 0.5 * (1.0 + np.tanh(0.5 * np.asarray(z, dtype=np.float64)))


def mean_nll(labels: np.ndarray, logits: np.ndarray) -> float:
    """Mean unweighted binary cross-entropy of ``logits`` (S,) against 0/1 ``labels`` (S,), nats."""
    y = np.asarray(labels, dtype=np.float64).ravel()
    z = np.asarray(logits, dtype=np.float64).ravel()
    return float(np.mean(np.logaddexp(0.0, z) - y * z))


def fit_calibration(method: Calibration, labels: np.ndarray, logits: np.ndarray) -> LogitCalibration:
    """The ``method`` calibration of maximal likelihood on ``labels`` / ``logits`` (validation windows).

    Newton's method with step halving on the mean NLL (plus :data:`RIDGE` · ((scale − 1)² + bias²)),
    which is convex in (scale, bias); starts from the identity.

    Args:
        method: The family; ``none`` returns the identity without looking at the data.
        labels: (S,) 0/1 ground truth with both classes present.
        logits: (S,) the model's pre-sigmoid scores.

    Raises:
        GraphsimInputError: Shapes differ, empty, non-finite logits, one class only, or the fit
            gives no scale > 0 (a model whose validation ranking is inverted).
    """
    if method is Calibration.NONE:
        return LogitCalibration()
    y = np.asarray(labels, dtype=np.float64).ravel()
    z = np.asarray(logits, dtype=np.float64).ravel()
    if y.shape != z.shape or y.size == 0:
        raise GraphsimInputError(f"calibration needs equal non-empty labels {y.shape} and logits {z.shape}")
    if not np.isfinite(z).all():
        raise GraphsimInputError("calibration needs finite logits")
    positives = float(y.sum())
    if positives == 0 or positives == y.size:
        raise GraphsimInputError("calibration needs validation windows of both classes")
    with_bias = method is Calibration.LOGISTIC
    design = np.stack([z, np.ones_like(z)], axis=1) if with_bias else z[:, None]  # (S, K)
    theta = np.array([1.0, 0.0]) if with_bias else np.array([1.0])
    prior = np.array([1.0, 0.0]) if with_bias else np.array([1.0])

    def objective(t: np.ndarray) -> float:
        u = design @ t
        return float(np.mean(np.logaddexp(0.0, u) - y * u) + RIDGE * np.sum((t - prior) ** 2))

    value = objective(theta)
    for _ in range(MAX_NEWTON_STEPS):
        p = sigmoid(design @ theta)
        grad = design.T @ (p - y) / y.size + 2 * RIDGE * (theta - prior)
        if np.max(np.abs(grad)) < GRADIENT_TOL:
            break
        hess = (design * (p * (1 - p))[:, None]).T @ design / y.size + 2 * RIDGE * np.eye(theta.size)
        step = np.linalg.solve(hess, grad)
        for _halving in range(60):
            candidate = theta - step
            new_value = objective(candidate)
            if new_value <= value:
                break
            step = step / 2
        else:
            break  # no decrease along the Newton direction: at the optimum up to rounding
        theta, value = candidate, new_value
    scale, bias = float(theta[0]), float(theta[1]) if with_bias else 0.0
    if not scale > 0:
        raise GraphsimInputError(f"calibration fit gave scale {scale:.3g} <= 0: the validation ranking is inverted")
    return LogitCalibration(method, scale, bias, windows=int(y.size), positive_rate=positives / y.size)
