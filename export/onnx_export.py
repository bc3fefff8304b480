"""The export of a trained model or run (its checkpoint: :mod:`graphsim.train.fit.checkpoint`) to
ONNX for ``graphsim.runtime``.

:func:`export_onnx` writes a model whose inputs are
:data:`graphsim.runtime.preprocessing.inputs.INPUT_NAMES` with dynamic batch (P) and node (N) axes and whose
``metadata_props`` are :meth:`ModelMetadata.to_props` (preprocessing config with feature scales,
threshold, window length, frame rate, input / output names and shapes, training data hash,
versions, and ``ModelMetadata.calibration``: the run's post-hoc calibration
(``graphsim.train.fit.calibration``), which is folded into the graph: the output is the calibrated
probability and the stored threshold applies to it, so the runtime needs no calibration code.

Exporter: ``torch.onnx.export(dynamo=True)`` (torch ≥ 2.9's default, needs ``onnxscript``). It
keeps every declared input even where a model ignores it (SF-GRU has no graph; the legacy
TorchScript exporter silently drops those, breaking the runtime's fixed feed) and maps
``nn.LSTM`` / ``nn.GRU`` onto single ONNX LSTM / GRU nodes.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import torch
from torch import nn

from graphsim.export.quantize import Int8Form, Int8InputLayer, calibration_feeds, quantize_int8
from graphsim.runtime.common.errors import GraphsimInputError, require_extra
from graphsim.runtime.preprocessing.inputs import DYNAMICS_DIM, INPUT_NAMES, OUTPUT_NAME, ModelMetadata
from graphsim.train.fit.checkpoint import calibration_description, load_checkpoint
from graphsim.train.models.registry import inference_copy

OPSET = 18
# Agreement required between onnxruntime and torch on the export-time self check.
EXPORT_CHECK_ATOL = 1e-5
# Constant folding limits (elements) for the post-export optimiser: large enough that the
# exporter's per-gate Slice / Concat reordering of the LSTM weights (512 x 512 in the paper
# model) is computed once at export instead of in every session.
FOLD_SIZE_LIMIT = 1 << 24
# Optimiser iterations: three give the graph the exporter's pass (two) followed by this one (two)
# gave, node for node (the last merges the padding mask's two Unsqueezes).
FOLD_ITERATIONS = 3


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
        # the exporter's own optimiser pass would fold what :func:`_fold_constants` folds anyway, with
        # smaller size limits; skipping it saves about a tenth of an export
        optimize=False,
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
    proto = strip_source_locations(_fold_constants(program.model_proto))
    onnx.helper.set_model_props(
        proto, dataclasses.replace(metadata, calibration=calibration_description(model)).to_props()
    )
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


_SOURCE_LOCATION_KEYS = ("namespace", "pkg.torch.onnx.", "pkg.onnxscript.")


def strip_source_locations(proto: onnx.ModelProto) -> onnx.ModelProto:
    """``proto`` without the exporter's per-node provenance (stack traces with the absolute paths of
    the exporting checkout, fx node names, module scopes, rewrite rule names), in place.

    They say where the exporting machine kept its source, not what the model computes, and they made
    two checkouts export different bytes for the same weights; nothing at inference reads them.
    """
    nodes = [*proto.graph.node, *(n for f in proto.functions for n in f.node)]
    for node in nodes:
        kept = [p for p in node.metadata_props if not p.key.startswith(_SOURCE_LOCATION_KEYS)]
        del node.metadata_props[:]
        node.metadata_props.extend(kept)
    return proto


def _fold_constants(proto: onnx.ModelProto) -> onnx.ModelProto:
    """The exported graph with every initializer-only subgraph precomputed (onnxscript optimiser)."""
    from onnxscript import optimizer

    return optimizer.optimize(
        proto, num_iterations=FOLD_ITERATIONS, input_size_limit=FOLD_SIZE_LIMIT, output_size_limit=FOLD_SIZE_LIMIT
    )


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
    form: Int8Form = Int8Form.U8S8_7BIT,
    input_layer: Int8InputLayer = Int8InputLayer.FP32,
) -> tuple[Path, ModelMetadata, float]:
    """``graphsim export RUN -o OUTPUT --precision int8 --calibration-data DIR``: the fp32 export
    (checked against torch as usual), then :func:`graphsim.export.quantize.quantize_int8`
    calibrated on DIR's validation windows (training windows when DIR has no validation split),
    in ``form`` with ``input_layer`` (:func:`~graphsim.export.quantize.quantize_int8`'s defaults).

    Returns:
        (``output``, the int8 model's metadata, max |Δp| int8 vs fp32 on the calibration windows).
    """
    import tempfile

    model, metadata = load_checkpoint(run)
    feeds = calibration_feeds(calibration_data, metadata, cache_dir=cache_dir)
    with tempfile.TemporaryDirectory() as tmp:
        fp32 = export_onnx(model, metadata, Path(tmp) / "fp32.onnx", opset)
        return quantize_int8(fp32, output, feeds, form=form, input_layer=input_layer)
