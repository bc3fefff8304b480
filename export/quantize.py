"""Int8 post-training quantisation of an exported model (``graphsim export --precision int8``).

Opt-in and a deviation from the trained fp32 function (named as such: the model id gets an
``-int8`` suffix): the weights are int8 and the activations are rounded to uint8 between the
layers, so probabilities move by up to a few hundredths (docs/benchmarks.md "int8: the form, and the
saturation invariant" gives the measured |Δp| and the test-split metrics). What is quantised, and how:

- every MatMul and Conv with a constant weight in the st-gcn layers except the first layer's (those
  that read the input features: :class:`Int8InputLayer`): static QDQ,
  per-output-channel symmetric **7-bit** weights (int8 in [-64, 64]), uint8 activations with
  min/max ranges calibrated on real windows; the Add of layer 1's temporal and residual
  convolutions too, so the int8 convolutions feed it directly. MatMuls of two activations (the
  adjacency aggregations) stay fp32: their ranges depend on each frame's graph.
- the LSTMs: dynamic quantisation (onnxruntime's ``DynamicQuantizeLSTM``: 7-bit int8 weights, the
  input quantised per call, so a target's probability depends slightly on the other targets of
  the call), since ONNX has no static int8 LSTM.

Everything else (masks, LeakyRelu, the attention over the LSTM states, the classifier) stays fp32.

**Why 7-bit weights** (:class:`Int8Form`; :mod:`graphsim.export.saturation` has the arithmetic):
onnxruntime's u8 x s8 kernels on x86 without VNNI (AVX2, AVX-512F) add pairs of products in int16
with saturation, so full-range int8 weights give different, wrong answers there and exact ones on
VNNI / AMX / ARM. With |w| <= 64 no pair can saturate and every ISA computes the same integers.
Measured on an AVX2-only AMD EPYC (Zen 3, no VNNI), the shipped fp32 model quantised on the
default benchmark's 640 validation windows (max |Δp| against fp32 on them; the same model's
integer kernels against its QDQ graph computed in float; sim-default test split; one (20, 100)
frame, thread CPU ms, all forms interleaved in one process on the shared machine):

=============  ===========  ===================  =======  ===========  ===========
form           max |Δp|     ints vs float QDQ    ROC-AUC  AUC (thr.)   frame ms
=============  ===========  ===================  =======  ===========  ===========
fp32           —            —                    0.856    0.758        11.80
u8s8 (8-bit)   0.275        0.271 (saturation)   0.855    0.740        8.54
s8s8           0.275        0.271 (made u8s8)    0.855    0.740        8.60
u8u8           0.040        9e-5                 0.857    0.754        9.88
u8s8-7bit      0.075        5e-5                 0.857    0.758        8.50
=============  ===========  ===================  =======  ===========  ===========

u8s8-7bit is the default: exact on every ISA, within 0.1 of fp32, the fp32 test metrics, and
the fastest. u8u8 is closer to fp32 but 16 % slower (its x86 kernel widens to int16) and
onnxruntime keeps its LSTM weights int8 at full range, which saturate again; s8s8 is rewritten
to u8s8 by onnxruntime on x86.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import os
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.inputs import INPUT_NAMES, OUTPUT_NAME, ModelMetadata

if TYPE_CHECKING:  # onnx (the train extra) is imported where used: `graphsim export --help` needs only the enums
    import onnx

INT8_SUFFIX = "-int8"
# Calibration windows drawn (seeded) from the data's validation split, and windows per batch.
CALIBRATION_WINDOWS = 640
CALIBRATION_BATCH = 32


class Int8Form(enum.Enum):
    """Integer types of the quantised MatMul / Conv / LSTM products (activations x weights).

    onnxruntime's u8 x s8 kernels on x86 without VNNI (AVX2, AVX-512 without VNNI) add each pair of
    adjacent products in int16 with saturation (``vpmaddubsw``): exact only while
    2 * 255 * max|w| <= 32767, i.e. |w| <= 64. VNNI, AMX and ARM dot-product kernels add in int32.
    """

    U8S8_7BIT = "u8s8-7bit"  # uint8 activations, int8 weights in [-64, 64]: exact on every ISA (default)
    U8S8 = "u8s8"  # full-range int8 weights: pair sums saturate on AVX2 / AVX-512 without VNNI
    U8U8 = "u8u8"  # uint8 st-gcn weights (widened to int16 on x86: exact, slower); LSTMs stay full-range int8
    S8S8 = "s8s8"  # int8 activations: onnxruntime turns them into uint8 on x86, so it saturates as u8s8

    @property
    def reduce_range(self) -> bool:
        """Whether the weights are quantised to 7 bits."""
        return self is Int8Form.U8S8_7BIT


class Int8InputLayer(enum.Enum):
    """Whether the weighted products that read the model's input features directly (the first st-gcn
    layer's spatial and residual 1 x 1 convolutions: no weighted MatMul / Conv upstream) are quantised.

    Their input is the 35 node features (positions, speeds, sizes, 0 / 1 flags, map context) under one
    uint8 scale per tensor, which leaves the small-ranged features a few levels: on the shipped
    recipe's by-scene fits it was most of the int8 error, and seed-dependent (max |Δp| on the 640
    validation windows, seeds 0 / 1 / 2: 0.163 / 0.086 / 0.070 quantised, 0.060 / 0.046 / 0.030 kept fp32).
    """

    FP32 = "fp32"  # kept float (default)
    INT8 = "int8"  # quantised like the later layers


class Precision(enum.Enum):
    """Arithmetic of an exported model."""

    FP32 = "fp32"  # the trained function (onnxruntime agrees with torch to 1e-5)
    INT8 = "int8"  # int8 weights / uint8 activations (a deviation, see the module docstring)


def calibration_feeds(
    data_dir: str | Path,
    metadata: ModelMetadata,
    windows: int = CALIBRATION_WINDOWS,
    batch_size: int = CALIBRATION_BATCH,
    seed: int = 0,
    cache_dir: str | Path | None = None,
) -> list[dict[str, np.ndarray]]:
    """Real model inputs for calibration: ``windows`` seeded-random windows of ``data_dir``'s
    validation split (its training split when it has none, as without a manifest; never the
    test split), prepared with the model's own preprocessing.

    Args:
        data_dir: Folder of labelled ``.mcap`` logs (as ``graphsim train --data``).
        metadata: The exported model's metadata (its preprocessing config and fitted scales).
        windows: How many windows (all of the split when it has fewer).
        batch_size: Windows per feed (padded to the batch's largest node count).
        seed: Sampling seed.
        cache_dir: Prepared-window cache (``None``: no cache).

    Returns:
        Feeds keyed by ONNX input name.

    Raises:
        GraphsimInputError: No validation or training windows in ``data_dir``, or ``windows`` /
            ``batch_size`` < 1.
    """
    from graphsim.train.data.config import DataConfig, Split
    from graphsim.train.data.windows import prepare_dataset

    if windows < 1 or batch_size < 1:
        raise GraphsimInputError(f"calibration windows and batch size must be >= 1, got {windows}, {batch_size}")
    config = DataConfig(fit_scales=False)
    data = prepare_dataset(data_dir, metadata.preprocess, config, cache_dir, progress=False, splits=[Split.VAL])
    if Split.VAL not in data.splits:
        data = prepare_dataset(data_dir, metadata.preprocess, config, cache_dir, progress=False, splits=[Split.TRAIN])
    split = data.get(Split.VAL if Split.VAL in data.splits else Split.TRAIN)
    picked = np.random.default_rng(seed).permutation(len(split))[:windows]
    return [split.batch(picked[i : i + batch_size]).feeds() for i in range(0, len(picked), batch_size)]


def _nodes_to_quantize(
    model: onnx.ModelProto, input_layer: Int8InputLayer = Int8InputLayer.FP32
) -> tuple[list[str], list[str]]:
    """(nodes to quantise, MatMul / Conv nodes to keep fp32) of a topologically sorted graph.

    Quantised: upstream of the LSTMs (the st-gcn layers), MatMul and Conv nodes whose weight
    (second input) is an initializer, except, with ``input_layer`` FP32, those with no such node
    upstream (the first layer's), and Adds of two Conv outputs (the residual sum, so the int8
    convolutions feed it without dequantising). Kept fp32: MatMuls of two activations and
    everything downstream of an LSTM (the attention's small products would quantise the
    hidden states the classifier reads, for no measurable time).
    """
    initializers = {i.name for i in model.graph.initializer}
    producers = {out: node.op_type for node in model.graph.node for out in node.output}
    downstream: set[str] = set()
    after_weighted: set[str] = set()
    quantized, kept = [], []
    for node in model.graph.node:
        after_lstm = node.op_type == "LSTM" or any(i in downstream for i in node.input)
        if after_lstm:
            downstream.update(node.output)
        first_layer = not any(i in after_weighted for i in node.input)
        weighted = node.op_type in ("MatMul", "Conv") and len(node.input) > 1 and node.input[1] in initializers
        if weighted or not first_layer:
            after_weighted.update(node.output)
        if node.op_type in ("MatMul", "Conv"):
            float_input = first_layer and input_layer is Int8InputLayer.FP32
            (quantized if weighted and not after_lstm and not float_input else kept).append(node.name)
        elif node.op_type == "Add" and not after_lstm and all(producers.get(i) == "Conv" for i in node.input):
            quantized.append(node.name)
    return quantized, kept


def _quantize_static_qdq(
    prepared: Path,
    static: Path,
    feeds: list[Mapping[str, np.ndarray]],
    quantized: list[str],
    kept: list[str],
    form: Int8Form,
) -> None:
    """Static QDQ quantisation of the MatMul / Conv / Add nodes in ``quantized``, calibrated on ``feeds``."""
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

    class Reader(CalibrationDataReader):
        """onnxruntime's calibration protocol over ``feeds``."""

        def __init__(self) -> None:
            self.feeds: Iterator[Mapping[str, np.ndarray]] = iter(feeds)

        def get_next(self) -> dict[str, np.ndarray] | None:
            feed = next(self.feeds, None)
            return None if feed is None else {name: np.asarray(feed[name], np.float32) for name in INPUT_NAMES}

    quantize_static(
        str(prepared),
        str(static),
        Reader(),
        quant_format=QuantFormat.QDQ,
        op_types_to_quantize=["MatMul", "Conv", "Add"],
        nodes_to_quantize=quantized,
        nodes_to_exclude=kept,
        per_channel=True,
        reduce_range=form.reduce_range,
        activation_type=QuantType.QInt8 if form is Int8Form.S8S8 else QuantType.QUInt8,
        weight_type=QuantType.QUInt8 if form is Int8Form.U8U8 else QuantType.QInt8,
    )


def _quantize_lstms(static: Path, partial: Path, form: Int8Form) -> None:
    """Dynamic quantisation of the LSTMs of ``static`` into ``partial`` (removed on failure)."""
    from onnxruntime.quantization import QuantType, quantize_dynamic

    # quantize_dynamic warns on the root logger that the (QDQ) model "is already quantized": it
    # is, on purpose, and only the LSTMs are left for it.
    root, level = logging.getLogger(), logging.getLogger().level
    root.setLevel(logging.ERROR)
    try:
        quantize_dynamic(
            str(static),
            str(partial),
            op_types_to_quantize=["LSTM"],
            reduce_range=form.reduce_range,
            weight_type=QuantType.QUInt8 if form is Int8Form.U8U8 else QuantType.QInt8,
        )
    except Exception:
        partial.unlink(missing_ok=True)
        raise
    finally:
        root.setLevel(level)


def _write_int8_metadata(partial: Path, metadata: ModelMetadata, source_props: dict[str, str]) -> ModelMetadata:
    """Replace the model properties of ``partial`` by the fp32 model's ``source_props`` with the int8
    metadata (``-int8`` model id) over them, so keys ModelMetadata does not parse (the folded
    calibration) are kept; that metadata."""
    import onnx

    model = onnx.load(str(partial))
    int8 = dataclasses.replace(metadata, model_id=metadata.model_id + INT8_SUFFIX)
    del model.metadata_props[:]
    onnx.helper.set_model_props(model, source_props | int8.to_props())
    model.doc_string = f"graphsim crossing model {int8.model_id} (int8 weights, uint8 activations)"
    onnx.save(model, str(partial))
    return int8


def quantize_int8(
    fp32_path: str | Path,
    output: str | Path,
    calibration: Iterable[Mapping[str, np.ndarray]],
    form: Int8Form = Int8Form.U8S8_7BIT,
    input_layer: Int8InputLayer = Int8InputLayer.FP32,
) -> tuple[Path, ModelMetadata, float]:
    """Write the int8 version of an fp32 export (see the module docstring for what is quantised).

    The metadata is the fp32 model's with ``-int8`` appended to the model id. The written file
    is loaded by onnxruntime and compared with the fp32 model on the calibration feeds;
    nothing is left at ``output`` when anything fails.

    Args:
        fp32_path: A model from :func:`graphsim.export.onnx_export.export_onnx`.
        output: The ``.onnx`` file to write.
        calibration: Real input feeds (:func:`calibration_feeds`).
        form: Integer types and weight range (:class:`Int8Form`; the default is the one that is
            exact on every ISA at the best measured accuracy and speed).
        input_layer: Whether the first layer's products stay fp32 (:class:`Int8InputLayer`).

    Returns:
        (``output``, the int8 model's metadata, max |Δp| between the int8 and the fp32 model on
        the calibration feeds).

    Raises:
        GraphsimInputError: No calibration feeds.
    """
    import onnx
    from onnxruntime.quantization.shape_inference import quant_pre_process

    feeds = list(calibration)
    if not feeds:
        raise GraphsimInputError("int8 quantisation needs at least one calibration batch")
    fp32_path, output = Path(fp32_path), Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    partial = output.with_name(output.name + ".partial")
    source = onnx.load(str(fp32_path), load_external_data=False)
    source_props = {p.key: p.value for p in source.metadata_props}
    metadata = ModelMetadata.from_props(source_props, str(fp32_path))
    with tempfile.TemporaryDirectory() as tmp:
        prepared, static = Path(tmp) / "prepared.onnx", Path(tmp) / "static.onnx"
        quant_pre_process(str(fp32_path), str(prepared))
        quantized, kept = _nodes_to_quantize(onnx.load(str(prepared)), input_layer)
        _quantize_static_qdq(prepared, static, feeds, quantized, kept, form)
        _quantize_lstms(static, partial, form)
    try:
        int8 = _write_int8_metadata(partial, metadata, source_props)
        max_diff = _max_diff(fp32_path, partial, feeds)
    except Exception:
        partial.unlink(missing_ok=True)
        raise
    os.replace(partial, output)
    return output, int8, max_diff


def quantize_onnx_int8(
    fp32_path: str | Path,
    output: str | Path,
    calibration_data: str | Path,
    cache_dir: str | Path | None = None,
    form: Int8Form = Int8Form.U8S8_7BIT,
    input_layer: Int8InputLayer = Int8InputLayer.FP32,
) -> tuple[Path, ModelMetadata, float]:
    """``graphsim export MODEL.onnx -o OUTPUT --precision int8 --calibration-data DIR``: quantise an
    already exported fp32 model (e.g. the shipped ``graphsim_default.onnx``, whose training run need
    not exist) on DIR's validation windows, prepared with the model's own metadata; no torch needed.

    Returns:
        As :func:`quantize_int8`.

    Raises:
        GraphsimInputError: ``fp32_path`` is missing, not a graphsim model, or already int8.
    """
    import onnx

    fp32_path = Path(fp32_path)
    if not fp32_path.is_file():
        raise GraphsimInputError(f"{fp32_path}: model file does not exist")
    try:
        source = onnx.load(str(fp32_path), load_external_data=False)
    except Exception as exc:  # onnx raises DecodeError and friends on a file that is not a model
        raise GraphsimInputError(f"{fp32_path}: not an ONNX model: {exc}") from exc
    metadata = ModelMetadata.from_props({p.key: p.value for p in source.metadata_props}, str(fp32_path))
    if metadata.model_id.endswith(INT8_SUFFIX) or any(n.op_type == "QuantizeLinear" for n in source.graph.node):
        raise GraphsimInputError(f"{fp32_path}: model '{metadata.model_id}' is already quantised; give the fp32 model")
    feeds = calibration_feeds(calibration_data, metadata, cache_dir=cache_dir)
    return quantize_int8(fp32_path, output, feeds, form=form, input_layer=input_layer)


def _max_diff(fp32_path: Path, int8_path: Path, feeds: list[Mapping[str, np.ndarray]]) -> float:
    import onnxruntime as ort

    sessions = [ort.InferenceSession(str(p), providers=["CPUExecutionProvider"]) for p in (fp32_path, int8_path)]
    diff = 0.0
    for feed in feeds:
        fp32, int8 = (s.run([OUTPUT_NAME], {n: feed[n] for n in INPUT_NAMES})[0] for s in sessions)
        diff = max(diff, float(np.max(np.abs(fp32 - int8))))
    if not np.isfinite(diff):
        raise RuntimeError("int8 model gives non-finite probabilities on the calibration windows")
    return diff
