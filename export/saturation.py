"""The int16 pair-sum saturation of u8 x s8 dot products on x86 CPUs without VNNI, as a checkable invariant.

onnxruntime's u8 x s8 GEMM and convolution kernels for AVX2 and AVX-512 without VNNI use
``vpmaddubsw``: each pair of adjacent products ``a[2j] * w[2j] + a[2j+1] * w[2j+1]`` (a uint8
activation, w an int8 weight) is added in int16 *with saturation* before the int32 accumulation.
With a <= 255 that is exact for every input only while ``2 * 255 * |w| <= 32767``, i.e.
``|w| <= 64`` (:data:`MAX_EXACT_WEIGHT`). VNNI (``vpdpbusd``), AMX and ARM's dot-product kernels
accumulate in int32 and never saturate, which is how a full-range int8 model can pass on one CPU
and be wrong on another. Int8 *activations* do not escape it on x86: onnxruntime rewrites
s8 x s8 QDQ pairs to u8 x s8 there (its ``QDQS8ToU8`` transform); u8 x u8 is widened to int16
and exact.

:func:`saturation_prone_weights` lists every int8 weight of a quantised model that can reach
such a kernel with a magnitude above 64; :func:`avx2_u8s8_matmul` computes what the AVX2 kernel
computes, for comparison with exact int32 arithmetic (:func:`exact_u8s8_matmul`) on any CPU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import onnx
from onnx import numpy_helper

INT16_MIN, INT16_MAX = -32768, 32767
# Largest |w| for which 2 * 255 * |w| fits in int16 (2 * 255 * 64 = 32640 <= 32767).
MAX_EXACT_WEIGHT = INT16_MAX // (2 * 255)
# Integer products and the input index of their weight (QDQ products are the float op after a DequantizeLinear).
_WEIGHT_INPUTS: dict[str, tuple[int, ...]] = {
    "MatMul": (1,),
    "Conv": (1,),
    "Gemm": (1,),
    "DynamicQuantizeLSTM": (1, 2),  # W and R; X and H are quantised to uint8 per call
    "MatMulInteger": (1,),
    "ConvInteger": (1,),
    "QLinearMatMul": (3,),
    "QLinearConv": (3,),
    "DynamicQuantizeMatMul": (1,),
    "MatMulIntegerToFloat": (1,),
}


@dataclass(frozen=True)
class ProneWeight:
    """An int8 weight that can saturate a u8 x s8 pair sum.

    Attributes:
        node: The product's node name.
        weight: The int8 initializer's name.
        max_abs: Its largest |value| (> :data:`MAX_EXACT_WEIGHT`).
    """

    node: str
    weight: str
    max_abs: int

    def __post_init__(self) -> None:
        if self.max_abs <= MAX_EXACT_WEIGHT:
            raise ValueError(f"{self.weight}: |w| <= {MAX_EXACT_WEIGHT} cannot saturate, got {self.max_abs}")


def int8_product_weights(model: onnx.ModelProto) -> dict[str, list[tuple[str, np.ndarray]]]:
    """``{product node name: [(initializer name, int8 array), ...]}`` for every product fed an int8 weight.

    A weight reaches a product directly (integer ops) or through one DequantizeLinear (QDQ).
    """
    inits = {i.name: i for i in model.graph.initializer}
    dequantised = {
        node.output[0]: node.input[0]
        for node in model.graph.node
        if node.op_type == "DequantizeLinear" and node.input[0] in inits
    }
    out: dict[str, list[tuple[str, np.ndarray]]] = {}
    for node in model.graph.node:
        for index in _WEIGHT_INPUTS.get(node.op_type, ()):
            if index >= len(node.input):
                continue
            name = dequantised.get(node.input[index], node.input[index])
            if name in inits and inits[name].data_type == onnx.TensorProto.INT8:
                out.setdefault(node.name, []).append((name, numpy_helper.to_array(inits[name])))
    return out


def saturation_prone_weights(model: onnx.ModelProto) -> list[ProneWeight]:
    """The int8 weights above :data:`MAX_EXACT_WEIGHT` in magnitude (empty: exact on every ISA)."""
    prone = []
    for node, weights in int8_product_weights(model).items():
        for name, values in weights:
            top = int(np.abs(values.astype(np.int32)).max(initial=0))
            if top > MAX_EXACT_WEIGHT:
                prone.append(ProneWeight(node, name, top))
    return prone


def exact_u8s8_matmul(a_u8: np.ndarray, w_s8: np.ndarray) -> np.ndarray:
    """(M, K) uint8 @ (K, N) int8 in exact int32 arithmetic (VNNI, AMX, ARM dot products): (M, N) int32."""
    return a_u8.astype(np.int32) @ w_s8.astype(np.int32)


def avx2_u8s8_matmul(a_u8: np.ndarray, w_s8: np.ndarray) -> np.ndarray:
    """(M, K) uint8 @ (K, N) int8 as the AVX2 kernel computes it: products of K rows 2j and 2j + 1
    added and clipped to int16 (``vpmaddubsw``), the pair sums then added in int32. An odd K is
    padded with a zero row, as the kernel's packing does. Returns (M, N) int32."""
    a = a_u8.astype(np.int32)
    w = w_s8.astype(np.int32)
    if a.shape[1] % 2:
        a = np.pad(a, ((0, 0), (0, 1)))
        w = np.pad(w, ((0, 1), (0, 0)))
    total = np.zeros((a.shape[0], w.shape[1]), dtype=np.int32)
    for k in range(0, a.shape[1], 2):
        pair = np.outer(a[:, k], w[k]) + np.outer(a[:, k + 1], w[k + 1])
        total += np.clip(pair, INT16_MIN, INT16_MAX)
    return total
