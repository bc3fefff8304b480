"""The shipped int8 model computes the same integers on every CPU (no int16 pair-sum saturation).

These tests fail on any CPU, VNNI or not, if a saturation-prone quantisation comes back: they
check the weights' range (the invariant) and emulate the AVX2 kernel's arithmetic in numpy.
Freshly exported models get the same checks in ``test_onnx_export.py``.
"""

import numpy as np
import onnx
import pytest

from graphsim.export.saturation import (
    MAX_EXACT_WEIGHT,
    ProneWeight,
    avx2_u8s8_matmul,
    exact_u8s8_matmul,
    int8_product_weights,
    saturation_prone_weights,
)
from graphsim.runtime.inference.predictor import shipped_model_path
from graphsim.runtime.preprocessing.preprocessor import Preprocessor
from graphsim.runtime.preprocessing.tracks import frame_from_proto
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene

from .int8_checks import first_layer_avx2_vs_exact


@pytest.fixture(scope="module")
def shipped_int8():
    return onnx.load(str(shipped_model_path("default-int8")))


def test_the_exact_weight_bound_is_the_int16_limit():
    assert 2 * 255 * MAX_EXACT_WEIGHT <= 32767 < 2 * 255 * (MAX_EXACT_WEIGHT + 1)
    a = np.full((1, 2), 255, np.uint8)
    for w in (MAX_EXACT_WEIGHT, -MAX_EXACT_WEIGHT):
        weights = np.full((2, 1), w, np.int8)
        assert avx2_u8s8_matmul(a, weights) == exact_u8s8_matmul(a, weights) == 2 * 255 * w
    over = np.full((2, 1), MAX_EXACT_WEIGHT + 1, np.int8)
    assert avx2_u8s8_matmul(a, over) == 32767 != exact_u8s8_matmul(a, over)  # clipped pair sum
    # pairs are adjacent rows of K: a large product next to a small one does not saturate
    a4, w4 = np.array([[255, 0, 255, 255]], np.uint8), np.array([[127], [127], [1], [1]], np.int8)
    assert avx2_u8s8_matmul(a4, w4) == exact_u8s8_matmul(a4, w4) == 255 * 127 + 2 * 255
    with pytest.raises(ValueError, match="cannot saturate"):
        ProneWeight("n", "w", MAX_EXACT_WEIGHT)


def test_shipped_int8_weights_are_all_within_the_exact_range(shipped_int8):
    weights = int8_product_weights(shipped_int8)
    # the check sees every int8 weight of the model: each int8 initializer is one of a product's weights
    int8_inits = {i.name for i in shipped_int8.graph.initializer if i.data_type == onnx.TensorProto.INT8}
    seen = {name for pairs in weights.values() for name, values in pairs if values.size > 1}
    assert seen == {i.name for i in shipped_int8.graph.initializer if i.name in int8_inits and len(i.dims) > 1}
    ops = {n.name: n.op_type for n in shipped_int8.graph.node}
    assert {ops[name] for name in weights} >= {"Conv", "MatMul", "DynamicQuantizeLSTM"}
    lstms = [n for n in shipped_int8.graph.node if n.op_type == "DynamicQuantizeLSTM"]
    assert lstms and all(len(weights[n.name]) == 2 for n in lstms)  # W and R of every LSTM
    assert saturation_prone_weights(shipped_int8) == []
    # the check itself can fail: one full-range weight is named with its node
    broken = onnx.ModelProto()
    broken.CopyFrom(shipped_int8)
    node, ((name, values),) = next((n, w) for n, w in int8_product_weights(broken).items() if len(w) == 1)
    tensor = next(i for i in broken.graph.initializer if i.name == name)
    values = values.copy()
    values.flat[0] = 127
    tensor.CopyFrom(onnx.numpy_helper.from_array(values, name))
    assert saturation_prone_weights(broken) == [ProneWeight(node, name, 127)]


def test_shipped_first_int8_layer_matches_exact_int32_arithmetic_under_avx2_emulation(shipped_int8):
    """The first quantised product (the first layer's, which reads the input features, stays fp32:
    ``Int8InputLayer``) on real activations in the upper half of the uint8 range: AVX2's pair sums equal
    exact int32. A full-range int8 weight could saturate them (``test_the_exact_weight_bound_is_the_int16_limit``)."""
    pre = Preprocessor(grid_lane_map(), _fp32_preprocess(shipped_int8))
    feeds = pre.prepare_frames([frame_from_proto(f) for f in synthetic_scene(20, 100, 5, seed=1)]).feeds()
    (avx2, exact), _, top = first_layer_avx2_vs_exact(shipped_int8, [feeds])
    assert top > 127
    np.testing.assert_array_equal(avx2, exact)
    float_weights = {i.name for i in shipped_int8.graph.initializer if i.data_type == onnx.TensorProto.FLOAT}
    first_conv = next(n for n in shipped_int8.graph.node if n.op_type in ("Conv", "MatMul"))
    assert first_conv.input[1] in float_weights  # the layer reading the input features is fp32


def _fp32_preprocess(model):
    from graphsim.runtime.preprocessing.inputs import ModelMetadata

    return ModelMetadata.from_props({p.key: p.value for p in model.metadata_props}).preprocess
