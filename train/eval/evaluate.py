"""Evaluate a training run or an exported ONNX model on labelled logs.

An ONNX file is scored through ``graphsim.runtime.inference.predictor.Predictor`` (the onnxruntime
session the runtime deploys), with the preprocessing config and threshold read from the
model's own metadata, so what gets measured is the deployed artifact. A run folder is scored
with its torch checkpoint (or ``logreg.json``). Both re-prepare the windows with the model's
preprocessing (its fitted feature scales, never refitted) and the same split settings, so a
run and its export see identical inputs.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from graphsim.runtime.common.configio import from_dict
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.train.data.config import DataConfig, Split
from graphsim.train.data.windows import PreparedData, WindowSet, prepare_dataset
from graphsim.train.eval.metrics import binary_metrics


@dataclass(frozen=True)
class Scorer:
    """Anything that turns windows into crossing probabilities.

    Attributes:
        source: What was loaded (path).
        kind: ``"onnx"``, ``"torch"`` or ``"logreg"``.
        model_id: The model's identifier.
        preprocess: Its preprocessing config.
        threshold: Its decision threshold.
        predict: (windows, batch size) -> (W,) probabilities (calibrated, as deployed).
        data_config: Split settings recorded with a run (None for ONNX files).
        raw_logits: (windows, batch size) -> (W,) the network's logits before any calibration
            (torch runs only; None otherwise).
    """

    source: str
    kind: str
    model_id: str
    preprocess: PreprocessConfig
    threshold: float
    predict: Callable[[WindowSet, int], np.ndarray]
    data_config: DataConfig | None = None
    raw_logits: Callable[[WindowSet, int], np.ndarray] | None = None


def _onnx_scorer(path: Path) -> Scorer:
    from graphsim.runtime.inference.predictor import Predictor

    predictor = Predictor(path)

    def run(windows: WindowSet, batch_size: int) -> np.ndarray:
        out = np.empty(len(windows), dtype=np.float64)
        for idx, batch in windows.iter_batches(batch_size):
            out[idx] = predictor.predict(batch)
        return out

    meta = predictor.metadata
    return Scorer(str(path), "onnx", meta.model_id, meta.preprocess, meta.threshold, run)


def _run_scorer(run_dir: Path) -> Scorer:
    from graphsim.train.fit.runs import read_run_config
    from graphsim.train.models.logreg import LOGREG_FILE, LogisticModel

    config = read_run_config(run_dir)
    try:
        data_config = from_dict(DataConfig, config["data"], "data")
    except (KeyError, TypeError) as exc:
        raise GraphsimInputError(f"{run_dir}/config.json: field 'data' missing or malformed") from exc
    if (run_dir / LOGREG_FILE).is_file():
        model = LogisticModel.load(run_dir)
        return Scorer(
            str(run_dir),
            "logreg",
            f"logreg-{config.get('training_data_hash', '')[:12]}",
            model.preprocess,
            model.threshold,
            lambda w, _b: model.predict_proba(w),
            data_config,
        )
    from graphsim.train.fit.checkpoint import load_checkpoint
    from graphsim.train.fit.trainer import predict, predict_logits
    from graphsim.train.models.calibrated import uncalibrated

    net, meta = load_checkpoint(run_dir)  # calibrated when the run is
    raw = uncalibrated(net)
    return Scorer(
        str(run_dir),
        "torch",
        meta.model_id,
        meta.preprocess,
        meta.threshold,
        lambda w, b: predict(net, w, b),
        data_config,
        lambda w, b: predict_logits(raw, w, b),
    )


def load_scorer(model: Path) -> Scorer:
    """A run folder or an ``.onnx`` file.

    Raises:
        GraphsimInputError: Neither a run folder nor an ONNX file.
    """
    if model.is_dir():
        return _run_scorer(model)
    if model.suffix == ".onnx":
        return _onnx_scorer(model)
    if not model.exists():
        raise GraphsimInputError(f"{model}: model does not exist (expected a run folder or an .onnx file)")
    raise GraphsimInputError(f"{model}: not a run folder or an .onnx file")


def eval_data_config(scorer: Scorer, override: DataConfig | None) -> DataConfig:
    """The run's split settings (or ``override``), never refitting feature scales."""
    base = override or scorer.data_config or DataConfig()
    return dataclasses.replace(base, fit_scales=False)


def evaluate_model(
    model: Path,
    data_dir: Path,
    split: Split | None = Split.TEST,
    data_config: DataConfig | None = None,
    cache_dir: Path | None = None,
    batch_size: int = 256,
    progress: bool = True,
    test_family: str | None = None,
) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """Score ``model`` on ``data_dir``'s ``split`` windows (``None``: all windows).

    ``test_family`` replaces the split settings' ``test_family`` (leave-one-family-out).

    Returns:
        (report, labels, probabilities): the JSON-ready report (metrics, model, data, counts)
        and the per-window arrays in storage order.
    """
    scorer = load_scorer(model)
    dc = _data_config(scorer, data_config, test_family)
    data, sets = _windows(scorer, data_dir, split, dc, cache_dir, progress)
    labels = np.concatenate([ws.labels for ws in sets])
    probs = np.concatenate([scorer.predict(ws, batch_size) for ws in sets])
    metrics = binary_metrics(labels, probs, scorer.threshold)
    report = {
        "model": scorer.source,
        "model_kind": scorer.kind,
        "model_id": scorer.model_id,
        "data": str(data_dir),
        "data_hash": data.data_hash,
        "split": "all" if split is None else split.value,
        "test_family": dc.test_family,
        "threshold": scorer.threshold,
        "metrics": metrics.to_json_dict(),
        "stats": data.stats,
    }
    return report, labels, probs


def _data_config(scorer: Scorer, data_config: DataConfig | None, test_family: str | None) -> DataConfig:
    """The split settings ``scorer`` is evaluated with; ``test_family`` (not None) replaces theirs."""
    dc = eval_data_config(scorer, data_config)
    return dc if test_family is None else dataclasses.replace(dc, test_family=test_family)


def _windows(
    scorer: Scorer,
    data_dir: Path,
    split: Split | None,
    dc: DataConfig,
    cache_dir: Path | None,
    progress: bool,
) -> tuple[PreparedData, list[WindowSet]]:
    """``data_dir`` prepared as ``scorer`` needs it, and the window sets of ``split`` (all: None)."""
    data = prepare_dataset(data_dir, scorer.preprocess, dc, cache_dir, progress, None if split is None else [split])
    return data, list(data.splits.values()) if split is None else [data.get(split)]


def raw_logits(
    run: Path,
    data_dir: Path,
    split: Split | None = Split.TEST,
    data_config: DataConfig | None = None,
    cache_dir: Path | None = None,
    batch_size: int = 256,
) -> tuple[np.ndarray, np.ndarray]:
    """(labels, logits) of a torch run's network before any calibration on ``split``'s windows
    (``None``: all), prepared as :func:`evaluate_model` prepares them; for comparing calibrations.

    Raises:
        GraphsimInputError: ``run`` is not a torch run folder.
    """
    scorer = load_scorer(run)
    if scorer.raw_logits is None:
        raise GraphsimInputError(f"{run}: raw logits need a torch run folder, got a {scorer.kind} model")
    _, sets = _windows(scorer, data_dir, split, _data_config(scorer, data_config, None), cache_dir, progress=False)
    labels = np.concatenate([ws.labels for ws in sets])
    return labels, np.concatenate([scorer.raw_logits(ws, batch_size) for ws in sets])


def write_report(report: dict[str, Any], path: Path) -> None:
    """Write the evaluation report as JSON."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=1, sort_keys=True))
