import json

import numpy as np
import pytest

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.inputs import GraphInputs


def _inputs(node_columns: np.ndarray | None, window_track_ids: tuple[str, ...] = ()) -> GraphInputs:
    p, n = (2, 3) if node_columns is None else node_columns.shape
    z = np.zeros
    return GraphInputs(
        target_track_ids=tuple(f"t{i}" for i in range(p)),
        nodes=z((p, 5, n, 35), np.float32),
        adjacency=z((p, 5, n, n), np.float32),
        node_mask=z((p, n), np.float32),
        ped_dynamics=z((p, 5, 4), np.float32),
        ego_dynamics=z((p, 5, 4), np.float32),
        node_columns=node_columns,
        window_track_ids=window_track_ids,
    )


def test_node_track_ids_name_each_real_node_and_skip_padding():
    ids = ("ego", "a", "b", "c")
    inputs = _inputs(np.array([[2, 0, 3], [1, 0, -1]]), ids)
    assert inputs.node_track_ids == (("b", "ego", "c"), ("a", "ego"))
    assert inputs.node_track_ids is inputs.node_track_ids  # built once


def test_node_track_ids_are_empty_without_node_columns():
    assert _inputs(None).node_track_ids == ()


def test_arrays_must_be_float32():
    with pytest.raises(GraphsimInputError, match="nodes must be float32"):
        GraphInputs(
            target_track_ids=("t",),
            nodes=np.zeros((1, 5, 2, 35)),
            adjacency=np.zeros((1, 5, 2, 2), np.float32),
            node_mask=np.zeros((1, 2), np.float32),
            ped_dynamics=np.zeros((1, 5, 4), np.float32),
            ego_dynamics=np.zeros((1, 5, 4), np.float32),
        )


def test_node_columns_must_match_the_node_count():
    z = np.zeros
    with pytest.raises(GraphsimInputError, match=r"node_columns must be \(1, 2\), got \(1, 3\)"):
        GraphInputs(
            target_track_ids=("t",),
            nodes=z((1, 5, 2, 35), np.float32),
            adjacency=z((1, 5, 2, 2), np.float32),
            node_mask=z((1, 2), np.float32),
            ped_dynamics=z((1, 5, 4), np.float32),
            ego_dynamics=z((1, 5, 4), np.float32),
            node_columns=z((1, 3), np.int64),
        )


def test_metadata_without_a_threshold_defaults_to_half_and_keeps_a_stored_rule():
    from graphsim.runtime.preprocessing.config import PreprocessConfig
    from graphsim.runtime.preprocessing.inputs import METADATA_PREFIX, ModelMetadata

    meta = ModelMetadata("m", PreprocessConfig(), threshold=0.27, threshold_rule="val_max_f1")
    props = meta.to_props()
    assert ModelMetadata.from_props(props) == meta
    dropped = (METADATA_PREFIX + "threshold", METADATA_PREFIX + "threshold_rule")
    old = {k: v for k, v in props.items() if k not in dropped}
    legacy = ModelMetadata.from_props(old)
    assert legacy.threshold == 0.5 and legacy.threshold_rule == "fixed"


def test_metadata_reads_and_writes_the_calibration_key_and_keeps_shipped_props_unchanged():
    import onnxruntime as ort

    from graphsim.runtime.inference.predictor import resolve_model_path
    from graphsim.runtime.preprocessing.config import PreprocessConfig
    from graphsim.runtime.preprocessing.inputs import CALIBRATION_KEY, ModelMetadata

    described = {"method": "logistic", "scale": 0.4, "bias": -1.3}
    meta = ModelMetadata("m", PreprocessConfig(), calibration=described)
    props = meta.to_props()
    assert props[CALIBRATION_KEY] == '{"bias": -1.3, "method": "logistic", "scale": 0.4}'
    assert ModelMetadata.from_props(props).calibration == described
    assert CALIBRATION_KEY not in ModelMetadata("m", PreprocessConfig()).to_props()
    with pytest.raises(GraphsimInputError, match="calibration must be a JSON object"):
        ModelMetadata.from_props({**props, CALIBRATION_KEY: "[1]"})
    for name in ("default", "default-int8", "paper"):
        path = resolve_model_path(name)
        session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        shipped = dict(session.get_modelmeta().custom_metadata_map)
        parsed = ModelMetadata.from_props(shipped, str(path))
        if CALIBRATION_KEY in shipped:  # read, and written back as the file holds it
            assert parsed.calibration == json.loads(shipped[CALIBRATION_KEY])
            assert parsed.to_props()[CALIBRATION_KEY] == shipped[CALIBRATION_KEY]
        else:
            assert parsed.calibration is None and CALIBRATION_KEY not in parsed.to_props()
