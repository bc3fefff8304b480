"""A training run's checkpoint: ``RUN/checkpoint.pt``, written and read back with the metadata its
export will carry.

Plain dicts, strings, floats and tensors only, so it loads with ``torch.load(weights_only=True)`` —
no pickled classes as an interface. ``graphsim eval RUN`` and ``graphsim export RUN``
(:mod:`graphsim.export.onnx_export`) read it through :func:`load_checkpoint`.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from graphsim.runtime.common.configio import from_dict, to_dict
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.runtime.preprocessing.inputs import ModelMetadata
from graphsim.train.fit.calibration import LogitCalibration
from graphsim.train.models.calibrated import CalibratedModel
from graphsim.train.models.config import ModelConfig, stored_model_config
from graphsim.train.models.registry import build_model

CHECKPOINT_NAME = "checkpoint.pt"
CHECKPOINT_KEYS = ("model_config", "preprocess_config", "state_dict", "threshold", "training_data_hash", "model_id")


def checkpoint_path(run: str | Path) -> Path:
    """``RUN/checkpoint.pt`` for a run folder, or ``run`` itself when it is a file."""
    run = Path(run)
    return run / CHECKPOINT_NAME if run.is_dir() else run


def save_checkpoint(
    path: str | Path,
    model: nn.Module,
    model_config: ModelConfig,
    preprocess_config: PreprocessConfig,
    threshold: float,
    training_data_hash: str,
    model_id: str,
    metrics: dict[str, float] | None = None,
    threshold_rule: str = "fixed",
    calibration: LogitCalibration | None = None,
) -> Path:
    """Write a weights-only-safe checkpoint (atomically: ``.partial`` then rename).

    Args:
        path: Target file, or a run folder (``checkpoint.pt`` inside it).
        model: The trained model (its state dict is saved, input normalisation included).
        model_config: Its architecture.
        preprocess_config: The preprocessing it was trained with (fitted feature scales).
        threshold: Decision threshold on the probability.
        training_data_hash: Hash of the training windows.
        model_id: Human-readable identifier.
        metrics: Validation metrics, name -> value.
        threshold_rule: How ``threshold`` was chosen (``graphsim.train.eval.threshold.ThresholdRule``).
        calibration: The logit calibration fitted after training (None: none); ``threshold``
            applies to the calibrated probability.

    Returns:
        The checkpoint file written.
    """
    path = Path(path)
    if path.is_dir() or path.suffix != ".pt":
        path = path / CHECKPOINT_NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "model_config": to_dict(model_config),
        "preprocess_config": to_dict(preprocess_config),
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "threshold": float(threshold),
        "threshold_rule": str(threshold_rule),
        "calibration": (calibration or LogitCalibration()).to_json_dict(),
        "training_data_hash": str(training_data_hash),
        "model_id": str(model_id),
        "metrics": {str(k): float(v) for k, v in (metrics or {}).items()},
    }
    partial = path.with_name(path.name + ".partial")
    torch.save(payload, partial)
    os.replace(partial, path)
    return path


def load_checkpoint(run: str | Path) -> tuple[nn.Module, ModelMetadata]:
    """Rebuild a trained model (in eval mode) and the metadata its export will carry.

    A calibrated run's model is a :class:`~graphsim.train.models.calibrated.CalibratedModel`
    around the network (its ``forward`` gives calibrated probabilities); checkpoints without the
    ``calibration`` key are uncalibrated.

    Args:
        run: A run folder (reads ``checkpoint.pt``) or a checkpoint file.

    Raises:
        GraphsimInputError: Missing / unreadable file, missing keys, or a config or state dict
            that does not match, naming the file and the key.
    """
    path = checkpoint_path(run)
    if not path.is_file():
        raise GraphsimInputError(f"{path}: no checkpoint (expected a run folder with {CHECKPOINT_NAME})")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise GraphsimInputError(f"{path}: not a graphsim checkpoint: {exc}") from exc
    if not isinstance(payload, dict):
        raise GraphsimInputError(f"{path}: checkpoint must be a mapping, got {type(payload).__name__}")
    missing = [k for k in CHECKPOINT_KEYS if k not in payload]
    if missing:
        raise GraphsimInputError(f"{path}: checkpoint key(s) {', '.join(missing)} missing")
    for key in ("model_config", "preprocess_config", "state_dict"):
        if not isinstance(payload[key], dict):
            raise GraphsimInputError(f"{path}: checkpoint key '{key}' must be a mapping")
    try:
        preprocess = from_dict(PreprocessConfig, payload["preprocess_config"], "preprocess_config")
        model_config = stored_model_config(payload["model_config"], preprocess)
        metadata = ModelMetadata(
            model_id=str(payload["model_id"]),
            preprocess=preprocess,
            threshold=float(payload["threshold"]),
            threshold_rule=str(payload.get("threshold_rule", "fixed")),
            model_config=payload["model_config"],
            training_data_hash=str(payload["training_data_hash"]),
        )
    except GraphsimInputError as exc:
        raise GraphsimInputError(f"{path}: {exc}") from exc
    calibration = LogitCalibration.from_json_dict(
        payload.get("calibration", LogitCalibration().to_json_dict()), f"{path}: checkpoint key 'calibration'"
    )
    model = build_model(model_config, preprocess)
    try:
        model.load_state_dict(payload["state_dict"])
    except (RuntimeError, TypeError, AttributeError) as exc:
        raise GraphsimInputError(f"{path}: state_dict does not match model_config: {exc}") from exc
    if not calibration.is_identity:
        model = CalibratedModel(model, calibration.scale, calibration.bias, calibration.to_json_dict())
    return model.eval(), dataclasses.replace(metadata, calibration=calibration_description(model))


def calibration_description(model: nn.Module) -> dict[str, Any]:
    """What ``ModelMetadata.calibration`` records of ``model``: its calibration (method ``none`` unless
    a CalibratedModel)."""
    return model.description if isinstance(model, CalibratedModel) else LogitCalibration().to_json_dict()
