"""Training runs: fit one model kind on prepared windows and save it as a run folder.

A run folder holds ``checkpoint.pt`` (torch models, see ``graphsim.train.fit.checkpoint``) or
``logreg.json`` (the floor), plus ``config.json`` (every config, the fitted feature scales
included), ``history.json`` (per-epoch loss and validation metrics) and ``metrics.json``
(final metrics per split). ``graphsim export RUN`` reads the checkpoint;
``graphsim eval RUN`` re-prepares the data with the run's preprocessing.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from graphsim.runtime.common.configio import to_dict
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.train.data.config import DataConfig, Split
from graphsim.train.data.windows import PreparedData, WindowSet, prepare_dataset
from graphsim.train.eval.metrics import BinaryMetrics, binary_metrics
from graphsim.train.eval.threshold import ThresholdRule, choose_threshold
from graphsim.train.fit.augment import Augmentation, augmenter
from graphsim.train.fit.calibration import Calibration, LogitCalibration, fit_calibration
from graphsim.train.fit.trainer import (
    TrainConfig,
    TrainResult,
    history_to_json,
    predict,
    predict_logits,
    train_model,
)
from graphsim.train.models.choice import ModelChoice, preprocess_for
from graphsim.train.models.config import ModelConfig
from graphsim.train.models.logreg import LogisticModel, fit_logreg


def monitor_split(data: PreparedData) -> tuple[WindowSet | None, str]:
    """Windows shown on the progress bar: the validation split, else the test split (display only)."""
    for split in (Split.VAL, Split.TEST):
        if split in data.splits:
            return data.splits[split], split.value
    return None, ""


@dataclass
class FittedModel:
    """A trained model of any choice, able to score windows.

    Attributes:
        choice: What was trained.
        preprocess: The preprocessing of its windows (fitted scales).
        threshold: Decision threshold (on the calibrated probability).
        threshold_rule: How it was chosen (a ``ThresholdRule`` value).
        calibration: The logit calibration fitted on validation (identity: none).
        torch_model: The torch network, uncalibrated (None for the logistic regression).
        model_config: Its architecture (None for the logistic regression).
        logreg: The logistic regression (None for torch models).
        result: The training history of torch models.
    """

    choice: ModelChoice
    preprocess: PreprocessConfig
    threshold: float
    threshold_rule: str = ThresholdRule.FIXED.value
    calibration: LogitCalibration = field(default_factory=LogitCalibration)
    torch_model: Any = None
    model_config: ModelConfig | None = None
    logreg: LogisticModel | None = None
    result: TrainResult | None = None

    def weights_digest(self) -> str:
        """sha256 over the fitted parameters (names, dtypes, shapes and bytes, in name order; the
        calibration's scale and bias unless it is the identity): two runs share a model id only when
        they share the function, whatever their configs."""
        if self.logreg is not None:
            arrays = {"coef": self.logreg.coef, "intercept": np.float64(self.logreg.intercept)}
            arrays |= {"mean": self.logreg.mean, "scale": self.logreg.scale}
        else:
            arrays = {k: v.detach().cpu().numpy() for k, v in self.torch_model.state_dict().items()}
        digest = hashlib.sha256()
        for name in sorted(arrays):
            value = np.ascontiguousarray(arrays[name])
            digest.update(f"{name}:{value.dtype.str}:{value.shape};".encode())
            digest.update(value.tobytes())
        if not self.calibration.is_identity:
            digest.update(np.array([self.calibration.scale, self.calibration.bias]).tobytes())
        return digest.hexdigest()

    def predict(self, windows: WindowSet, batch_size: int = 256) -> np.ndarray:
        """(W,) crossing probabilities (calibrated; a logistic regression's calibration is folded into it)."""
        if self.logreg is not None:
            return self.logreg.predict_proba(windows)
        if self.calibration.is_identity:
            return predict(self.torch_model, windows, batch_size)
        return self.calibration.probabilities(predict_logits(self.torch_model, windows, batch_size))


def fit(
    choice: ModelChoice,
    data: PreparedData,
    train_config: TrainConfig,
    model_overrides: dict[str, Any] | None = None,
    progress: bool = True,
) -> FittedModel:
    """Train ``choice`` on ``data``'s training split.

    Args:
        choice: Model to train.
        data: Windows prepared with :func:`preprocess_for` of ``choice``.
        train_config: Optimisation settings (the logistic regression uses only seed and threshold).
        model_overrides: ``ModelConfig`` fields to change (Tables I and III).
        progress: Show the progress bar.
    """
    train = data.get(Split.TRAIN)
    network_only = train_config.distill_from or train_config.augmentation is not Augmentation.NONE
    if choice is ModelChoice.LOGREG and network_only:
        # it fits by one solver pass over the windows as they are: no batches to augment, no target to soften
        raise GraphsimInputError("train config 'distill_from' and 'augmentation' need a network; logreg takes neither")
    augment = augmenter(train_config.augmentation, data.preprocess)
    if choice is ModelChoice.LOGREG:
        model = fit_logreg(train, data.preprocess, seed=train_config.seed, threshold=train_config.threshold)
        fitted = FittedModel(choice, data.preprocess, model.threshold, logreg=model)
        fitted = with_calibration(fitted, data, train_config)
        # the calibration is affine in the logit, so it folds exactly into the coefficients logreg.json stores
        a, b = fitted.calibration.scale, fitted.calibration.bias
        fitted.logreg = dataclasses.replace(model, coef=a * model.coef, intercept=a * model.intercept + b)
        fitted = with_chosen_threshold(fitted, data, train_config)
        fitted.logreg = dataclasses.replace(fitted.logreg, threshold=fitted.threshold)
        return fitted
    from graphsim.train.models.registry import build_model, fit_input_normalization

    assert choice.kind is not None
    model_config = dataclasses.replace(ModelConfig(kind=choice.kind), **(model_overrides or {}))
    val, val_name = monitor_split(data)
    factory: Callable[[], Any] = lambda: build_model(model_config, data.preprocess)  # noqa: E731 - seeded inside train_model
    soft = None
    if train_config.distill_from:
        from graphsim.train.fit.distill import teacher_probabilities

        soft = teacher_probabilities(train_config.distill_from, train, data.preprocess, train_config.eval_batch_size)
    result = train_model(factory, fit_input_normalization, train, val, train_config, progress, val_name, soft, augment)
    model = FittedModel(choice, data.preprocess, train_config.threshold, torch_model=result.model)
    model.model_config, model.result = model_config, result
    return with_chosen_threshold(with_calibration(model, data, train_config), data, train_config)


def _validation(data: PreparedData) -> WindowSet | None:
    """The validation split when it has windows of both classes (else nothing is fitted on it)."""
    val = data.splits.get(Split.VAL)
    if val is None or val.num_positive == 0 or val.num_positive == len(val):
        return None
    return val


def with_calibration(model: FittedModel, data: PreparedData, train_config: TrainConfig) -> FittedModel:
    """``model`` with its logit calibration fitted by ``train_config.calibration`` on the validation
    split (none when the data has no validation split with both classes: never the test split)."""
    val = _validation(data)
    if train_config.calibration is Calibration.NONE or val is None:
        model.calibration = LogitCalibration()
        return model
    if model.logreg is not None:
        logits = model.logreg.logits(val)
    else:
        logits = predict_logits(model.torch_model, val, train_config.eval_batch_size)
    model.calibration = fit_calibration(train_config.calibration, val.labels, logits)
    return model


def with_chosen_threshold(model: FittedModel, data: PreparedData, train_config: TrainConfig) -> FittedModel:
    """``model`` with its threshold chosen by ``train_config.threshold_rule`` on the validation
    split's (calibrated) probabilities (the fixed threshold when the data has none: the test split
    is never used)."""
    rule = train_config.threshold_rule
    val = data.splits.get(Split.VAL)
    if rule is ThresholdRule.FIXED or val is None or val.num_positive == 0:
        model.threshold, model.threshold_rule = train_config.threshold, ThresholdRule.FIXED.value
        return model
    probs = model.predict(val, train_config.eval_batch_size)
    model.threshold = choose_threshold(rule, train_config.threshold, val.labels, probs)
    model.threshold_rule = rule.value
    return model


def evaluate_splits(model: FittedModel, data: PreparedData, batch_size: int = 256) -> dict[str, BinaryMetrics]:
    """Metrics of ``model`` on every split of ``data``."""
    return {
        split.value: binary_metrics(ws.labels, model.predict(ws, batch_size), model.threshold)
        for split, ws in data.splits.items()
    }


def flat_metrics(metrics: dict[str, BinaryMetrics]) -> dict[str, float]:
    """``{"<split>_<metric>": value}`` without NaNs (checkpoint metadata)."""
    out = {}
    for split, m in metrics.items():
        for name, value in m.to_json_dict().items():
            if value is not None and not (isinstance(value, float) and math.isnan(value)):
                out[f"{split}_{name}"] = float(value)
    return out


@dataclass(frozen=True)
class RunSummary:
    """What ``graphsim train`` reports.

    Attributes:
        run_dir: The run folder.
        metrics: Final metrics per split.
        stats: Data counts.
        prepare_wall_s: Data preparation (or cache load) wall time, s.
        train_wall_s: Optimisation wall time, s (the whole fit for the logistic regression).
        windows_per_s: Training throughput over all epochs (NaN for the logistic regression).
        epochs: Epochs trained.
        model_id: Identifier of the checkpoint.
        extra: Further JSON-ready entries of ``metrics.json`` (the fitted calibration and threshold).
    """

    run_dir: Path
    metrics: dict[str, BinaryMetrics]
    stats: dict[str, int]
    prepare_wall_s: float
    train_wall_s: float
    windows_per_s: float
    epochs: int
    model_id: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json_dict(self) -> dict[str, Any]:
        """Plain values."""
        return {
            "run_dir": str(self.run_dir),
            "model_id": self.model_id,
            "metrics": {k: m.to_json_dict() for k, m in self.metrics.items()},
            "stats": self.stats,
            "prepare_wall_s": self.prepare_wall_s,
            "train_wall_s": self.train_wall_s,
            "windows_per_s": None if math.isnan(self.windows_per_s) else self.windows_per_s,
            "epochs": self.epochs,
            **self.extra,
        }


def train_run(
    data_dir: Path,
    run_dir: Path,
    choice: ModelChoice,
    train_config: TrainConfig,
    preprocess: PreprocessConfig | None = None,
    data_config: DataConfig | None = None,
    model_overrides: dict[str, Any] | None = None,
    cache_dir: Path | None = None,
    model_id: str | None = None,
    progress: bool = True,
) -> RunSummary:
    """Prepare ``data_dir``, train ``choice`` and write the run folder ``run_dir``."""
    data_config = data_config or DataConfig()
    pre = preprocess_for(choice, preprocess or PreprocessConfig())
    if choice is not ModelChoice.LOGREG:
        # imported before training, so a broken install fails now and not after the last epoch
        from graphsim.train.fit.checkpoint import save_checkpoint
    start = time.perf_counter()
    data = prepare_dataset(data_dir, pre, data_config, cache_dir, progress)
    prepare_s = time.perf_counter() - start
    start = time.perf_counter()
    model = fit(choice, data, train_config, model_overrides, progress)
    fit_s = time.perf_counter() - start
    metrics = evaluate_splits(model, data, train_config.eval_batch_size)
    run_dir.mkdir(parents=True, exist_ok=True)
    training_hash = data.training_hash()
    model_id = model_id or f"graphsim-{choice.value}-{model.weights_digest()[:12]}"
    if model.logreg is not None:
        model.logreg.save(run_dir)
        history: list[dict[str, Any]] = []
        train_s, wps, epochs = fit_s, math.nan, 0
    else:
        assert model.result is not None and model.model_config is not None
        save_checkpoint(
            run_dir,
            model.torch_model,
            model.model_config,
            data.preprocess,
            model.threshold,
            training_hash,
            model_id,
            flat_metrics(metrics),
            threshold_rule=model.threshold_rule,
            calibration=model.calibration,
        )
        history = history_to_json(model.result.history)
        train_s, wps, epochs = model.result.train_wall_s, model.result.windows_per_s, len(model.result.history)
    config = {
        "model": choice.value,
        "train": to_dict(train_config),
        "data": to_dict(data_config),
        "model_config": None if model.model_config is None else to_dict(model.model_config),
        "preprocess": to_dict(data.preprocess),
        "data_dir": str(data_dir),
        "data_hash": data.data_hash,
        "training_data_hash": training_hash,
        "stats": data.stats,
    }
    (run_dir / "config.json").write_text(json.dumps(config, indent=1, sort_keys=True))
    (run_dir / "history.json").write_text(json.dumps(history, indent=1))
    fitted_on_val = {
        "calibration": model.calibration.to_json_dict(),
        "threshold": model.threshold,
        "threshold_rule": model.threshold_rule,
    }
    summary = RunSummary(run_dir, metrics, data.stats, prepare_s, train_s, wps, epochs, model_id, fitted_on_val)
    (run_dir / "metrics.json").write_text(json.dumps(summary.to_json_dict(), indent=1))
    return summary


def read_run_config(run_dir: Path) -> dict[str, Any]:
    """``RUN/config.json``.

    Raises:
        GraphsimInputError: Missing or not JSON.
    """
    path = run_dir / "config.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise GraphsimInputError(f"{path}: not a graphsim training run ({exc})") from exc
