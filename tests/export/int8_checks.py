"""Checks of a quantised model's integer arithmetic that hold on any CPU (shared by the int8 tests)."""

import numpy as np
import onnx
import onnxruntime as ort
from onnx import helper, numpy_helper

from graphsim.export.saturation import avx2_u8s8_matmul, exact_u8s8_matmul


def pointwise_products(model):
    """The QDQ MatMuls and 1x1 Convs with an int8 weight: [(node, uint8 input tensor name, (K, N) int8 weight)]."""
    inits = {i.name: i for i in model.graph.initializer}
    producer = {out: node for node in model.graph.node for out in node.output}
    out = []
    for node in model.graph.node:
        if node.op_type not in ("MatMul", "Conv") or node.input[1] not in producer:
            continue
        w_dq, a_dq = producer[node.input[1]], producer.get(node.input[0])
        if w_dq.op_type != "DequantizeLinear" or a_dq is None or a_dq.op_type != "DequantizeLinear":
            continue
        w = numpy_helper.to_array(inits[w_dq.input[0]])
        if w.dtype != np.int8 or (node.op_type == "Conv" and w.shape[2:] != (1, 1)):
            continue
        out.append((node, a_dq.input[0], w.reshape(w.shape[0], -1).T if node.op_type == "Conv" else w))
    return out


def uint8_inputs(model, names, feeds):
    """The uint8 tensors ``names`` on ``feeds``, from the QDQ graph run unfused (no integer kernels)."""
    probe = onnx.ModelProto()
    probe.CopyFrom(model)
    probe.graph.output.extend(helper.make_tensor_value_info(n, onnx.TensorProto.UINT8, None) for n in names)
    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    session = ort.InferenceSession(probe.SerializeToString(), options, providers=["CPUExecutionProvider"])
    return session.run(list(names), feeds)


def first_layer_avx2_vs_exact(model, feeds_list, rows=4000):
    """(AVX2-emulated, exact int32) accumulators of the first quantised layer on ``feeds_list``
    (the first ``rows`` rows of its im2col input; ``None``: all), and the same with its weights requantised to the
    full int8 range (-127..127 per output channel). Also returns the uint8 input's maximum."""
    node, name, w = pointwise_products(model)[0]
    parts = []
    for feeds in feeds_list:
        (a,) = uint8_inputs(model, [name], feeds)
        parts.append((np.moveaxis(a, 1, -1) if node.op_type == "Conv" else a).reshape(-1, w.shape[0]))
    a = np.concatenate(parts)[:rows]
    assert a.dtype == np.uint8
    scale = np.abs(w).max(axis=0).clip(min=1) / 127  # per channel; exactly what full 8 bits would store
    full = np.round(w / scale).astype(np.int8)
    exact, full_exact = exact_u8s8_matmul(a, w), exact_u8s8_matmul(a, full)
    return (avx2_u8s8_matmul(a, w), exact), (avx2_u8s8_matmul(a, full), full_exact), int(a.max())
