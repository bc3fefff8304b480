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
from graphsim.train.data.windows import WindowSet, prepare_dataset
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
        predict: (windows, batch size) -> (W,) probabilities.
        data_config: Split settings recorded with a run (None for ONNX files).
    """

    source: str
    kind: str
    model_id: str
    preprocess: PreprocessConfig
    threshold: float
    predict: Callable[[WindowSet, int], np.ndarray]
    data_config: DataConfig | None = None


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
    from graphsim.export.onnx_export import load_checkpoint
    from graphsim.train.fit.trainer import predict

    net, meta = load_checkpoint(run_dir)
    return Scorer(
        str(run_dir),
        "torch",
        meta.model_id,
        meta.preprocess,
        meta.threshold,
        lambda w, b: predict(net, w, b),
        data_config,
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
    dc = eval_data_config(scorer, data_config)
    if test_family is not None:
        dc = dataclasses.replace(dc, test_family=test_family)
    data = prepare_dataset(data_dir, scorer.preprocess, dc, cache_dir, progress, None if split is None else [split])
    sets = list(data.splits.values()) if split is None else [data.get(split)]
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
        "threshold": scorer.threshold,
        "metrics": metrics.to_json_dict(),
        "stats": data.stats,
    }
    return report, labels, probs


def write_report(report: dict[str, Any], path: Path) -> None:
    """Write the evaluation report as JSON."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=1, sort_keys=True))
