"""No shipped model carries the exporting checkout's source locations (fresh exports: test_onnx_export)."""

from __future__ import annotations

from pathlib import Path

import onnx
import pytest

from graphsim.export.onnx_export import strip_source_locations

MODELS = Path(__file__).resolve().parents[2] / "runtime" / "models"


def _location_props(proto: onnx.ModelProto) -> list[str]:
    return [p.key for n in proto.graph.node for p in n.metadata_props if p.key.startswith(("pkg.", "namespace"))]


@pytest.mark.parametrize("name", sorted(p.name for p in MODELS.glob("*.onnx")))
def test_shipped_models_carry_no_stack_traces_or_paths(name):
    raw = (MODELS / name).read_bytes()
    assert b'File "' not in raw and b"site-packages" not in raw
    assert _location_props(onnx.load(str(MODELS / name))) == []


def test_strip_keeps_other_node_props_and_drops_the_exporters():
    node = onnx.helper.make_node("Relu", ["x"], ["y"])
    onnx.helper.set_metadata_props(
        node, {"pkg.torch.onnx.stack_trace": 'File "/x/y.py", line 1', "namespace": "a", "keep": "1"}
    )
    graph = onnx.helper.make_graph(
        [node],
        "g",
        [onnx.helper.make_tensor_value_info("x", onnx.TensorProto.FLOAT, [1])],
        [onnx.helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [1])],
    )
    proto = strip_source_locations(onnx.helper.make_model(graph))
    assert [(p.key, p.value) for p in proto.graph.node[0].metadata_props] == [("keep", "1")]
