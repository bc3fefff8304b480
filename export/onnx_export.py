"""Training-run checkpoints and their export to ONNX for ``graphsim.runtime``.

A training run folder RUN holds ``RUN/checkpoint.pt`` (:func:`save_checkpoint`): plain dicts,
strings, floats and tensors only, so it loads with ``torch.load(weights_only=True)`` — no
pickled classes as an interface. :func:`export_onnx` writes a model whose inputs are
:data:`graphsim.runtime.preprocessing.inputs.INPUT_NAMES` with dynamic batch (P) and node (N) axes and whose
``metadata_props`` are :meth:`ModelMetadata.to_props` (preprocessing config with feature scales,
threshold, window length, frame rate, input / output names and shapes, training data hash,
versions) plus ``graphsim.calibration``, the run's post-hoc calibration
(``graphsim.train.fit.calibration``), which is folded into the graph: the output is the calibrated
probability and the stored threshold applies to it, so the runtime needs no calibration code.

Exporter: ``torch.onnx.export(dynamo=True)`` (torch ≥ 2.9's default, needs ``onnxscript``). It
keeps every declared input even where a model ignores it (SF-GRU has no graph; the legacy
TorchScript exporter silently drops those, breaking the runtime's fixed feed) and maps
``nn.LSTM`` / ``nn.GRU`` onto single ONNX LSTM / GRU nodes.
"""

from __future__ import annotations

import json
import logging
import math
import os
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import onnx
import torch
from torch import nn

from graphsim.runtime.common.configio import from_dict, to_dict
from graphsim.runtime.common.errors import GraphsimInputError, require_extra
from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.runtime.preprocessing.inputs import DYNAMICS_DIM, INPUT_NAMES, OUTPUT_NAME, ModelMetadata
from graphsim.train.fit.calibration import METADATA_KEY as CALIBRATION_KEY
from graphsim.train.fit.calibration import LogitCalibration
from graphsim.train.models.calibrated import CalibratedModel
from graphsim.train.models.config import ModelConfig, stored_model_config
from graphsim.train.models.registry import build_model

if TYPE_CHECKING:
    from graphsim.export.quantize import Int8Form

CHECKPOINT_NAME = "checkpoint.pt"
OPSET = 18
CHECKPOINT_KEYS = ("model_config", "preprocess_config", "state_dict", "threshold", "training_data_hash", "model_id")
# Agreement required between onnxruntime and torch on the export-time self check.
EXPORT_CHECK_ATOL = 1e-5
# Constant folding limits (elements) for the post-export optimiser: large enough that the
# exporter's per-gate Slice / Concat reordering of the LSTM weights (512 x 512 in the paper
# model) is computed once at export instead of in every session.
FOLD_SIZE_LIMIT = 1 << 24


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
    if calibration.is_identity:
        return model.eval(), metadata
    return CalibratedModel(model, calibration.scale, calibration.bias, calibration.to_json_dict()).eval(), metadata


def calibration_props(model: nn.Module) -> dict[str, str]:
    """The :data:`CALIBRATION_KEY` metadata of ``model`` (method ``none`` unless a CalibratedModel)."""
    description = model.description if isinstance(model, CalibratedModel) else LogitCalibration().to_json_dict()
    return {CALIBRATION_KEY: json.dumps(description, sort_keys=True)}


def example_inputs(
    metadata: ModelMetadata, targets: int = 3, nodes: int = 4, seed: int = 0
) -> tuple[torch.Tensor, ...]:
    """Random inputs with the model's shapes; P and N ≥ 2 so the exporter keeps them symbolic.

    Returns:
        (nodes, adjacency, node_mask, ped_dynamics, ego_dynamics) float32 tensors.
    """
    gen = torch.Generator().manual_seed(seed)
    t, q = metadata.preprocess.window_frames, metadata.preprocess.num_node_features
    mask = torch.ones(targets, nodes)
    if targets > 0 and nodes > 1:
        mask[0, -1] = 0.0  # one padded node, so the masking path is traced
    return (
        torch.rand(targets, t, nodes, q, generator=gen),
        torch.rand(targets, t, nodes, nodes, generator=gen),
        mask,
        torch.randn(targets, t, DYNAMICS_DIM, generator=gen),
        torch.randn(targets, t, DYNAMICS_DIM, generator=gen),
    )


def _dynamic_shapes() -> dict[str, dict[int, Any]]:
    batch = torch.export.Dim("P", min=1)
    nodes = torch.export.Dim("N", min=1)
    return {
        "nodes": {0: batch, 2: nodes},
        "adjacency": {0: batch, 2: nodes, 3: nodes},
        "node_mask": {0: batch, 1: nodes},
        "ped_dynamics": {0: batch},
        "ego_dynamics": {0: batch},
    }


def _torch_export(model: nn.Module, metadata: ModelMetadata, opset: int) -> Any:
    return torch.onnx.export(
        model,
        example_inputs(metadata),
        input_names=list(INPUT_NAMES),
        output_names=[OUTPUT_NAME],
        opset_version=opset,
        dynamic_shapes=_dynamic_shapes(),
        dynamo=True,
        verbose=False,
    )


def export_onnx(model: nn.Module, metadata: ModelMetadata, output: str | Path, opset: int = OPSET) -> Path:
    """Export ``model`` to ONNX with ``metadata`` and check it.

    The written file passes ``onnx.checker`` (full check) and, on random inputs of a different
    P and N than traced, onnxruntime agrees with torch to :data:`EXPORT_CHECK_ATOL`; otherwise
    nothing is left at ``output``.

    Args:
        model: A model from ``build_model`` (set to eval mode here).
        metadata: What the runtime needs (``ModelMetadata.to_props`` becomes ``metadata_props``).
        output: The ``.onnx`` file to write.
        opset: ONNX opset (≥ 17).

    Returns:
        ``output``.

    Raises:
        GraphsimInputError: ``opset`` < 17.
        RuntimeError: The exported graph fails the checker or disagrees with torch.
    """
    require_extra("onnxscript", "train")
    # Imported here, not at module level: a training process that loaded an older
    # graphsim.train.models.registry before this file changed still imports save_checkpoint from here.
    from graphsim.train.models.registry import inference_copy

    if opset < 17:
        raise GraphsimInputError(f"opset must be >= 17, got {opset}")
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    partial = output.with_name(output.name + ".partial")
    model = model.eval()
    # Exact inference rewrites (BatchNorm folded into the convolutions, the target-only layer as
    # GEMMs); the self check below compares the export against ``model`` itself, so the rewrite
    # is verified too.
    inference = inference_copy(model)
    # The exporter's own chatter (torch-internal deprecations, "torchvision is not installed")
    # says nothing about this model; real failures still raise.
    registry_log = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = registry_log.level
    registry_log.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            warnings.simplefilter("ignore", UserWarning)
            program = _torch_export(inference, metadata, opset)
    finally:
        registry_log.setLevel(level)
    proto = _fold_constants(program.model_proto)
    onnx.helper.set_model_props(proto, metadata.to_props() | calibration_props(model))
    proto.doc_string = f"graphsim crossing model {metadata.model_id}"
    try:
        onnx.checker.check_model(proto, full_check=True)
        onnx.save(proto, partial)
        _check_against_torch(model, partial, metadata)
    except Exception:
        partial.unlink(missing_ok=True)
        raise
    os.replace(partial, output)
    return output


def _fold_constants(proto: onnx.ModelProto) -> onnx.ModelProto:
    """The exported graph with every initializer-only subgraph precomputed (onnxscript optimiser)."""
    from onnxscript import optimizer

    return optimizer.optimize(proto, input_size_limit=FOLD_SIZE_LIMIT, output_size_limit=FOLD_SIZE_LIMIT)


def _check_against_torch(model: nn.Module, path: Path, metadata: ModelMetadata) -> None:
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    inputs = example_inputs(metadata, targets=5, nodes=7, seed=1)
    got = session.run([OUTPUT_NAME], {name: x.numpy() for name, x in zip(INPUT_NAMES, inputs, strict=True)})[0]
    with torch.no_grad():
        want = model(*inputs).numpy()
    err = float(np.max(np.abs(got - want)))
    if not math.isfinite(err) or err > EXPORT_CHECK_ATOL:
        raise RuntimeError(f"exported model disagrees with torch: max |Δp| = {err:.3g} > {EXPORT_CHECK_ATOL}")


def export_run(run: str | Path, output: str | Path, opset: int = OPSET) -> tuple[Path, ModelMetadata]:
    """``graphsim export RUN -o OUTPUT``: load the run's checkpoint and export it."""
    model, metadata = load_checkpoint(run)
    return export_onnx(model, metadata, output, opset), metadata


def export_run_int8(
    run: str | Path,
    output: str | Path,
    calibration_data: str | Path,
    opset: int = OPSET,
    cache_dir: Path | None = None,
    form: Int8Form | None = None,
) -> tuple[Path, ModelMetadata, float]:
    """``graphsim export RUN -o OUTPUT --precision int8 --calibration-data DIR``: the fp32 export
    (checked against torch as usual), then :func:`graphsim.export.quantize.quantize_int8`
    calibrated on DIR's validation windows (training windows when DIR has no validation split),
    in ``form`` (``None``: :func:`~graphsim.export.quantize.quantize_int8`'s default).

    Returns:
        (``output``, the int8 model's metadata, max |Δp| int8 vs fp32 on the calibration windows).
    """
    import tempfile

    from graphsim.export.quantize import calibration_feeds, quantize_int8

    model, metadata = load_checkpoint(run)
    feeds = calibration_feeds(calibration_data, metadata, cache_dir=cache_dir)
    with tempfile.TemporaryDirectory() as tmp:
        fp32 = export_onnx(model, metadata, Path(tmp) / "fp32.onnx", opset)
        return quantize_int8(fp32, output, feeds) if form is None else quantize_int8(fp32, output, feeds, form=form)
