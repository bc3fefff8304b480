"""Export round trip on real preprocessed windows.

The windows come from a short SUMO log simulated inside the test (``graphsim sim``, when the
``sim`` extra is installed) or, without SUMO, from a synthetic street scene
(``tests/export/scene.py``: protobuf frames built in the test); either way they go through the
runtime's real ``Preprocessor``, the code the deployed predictor runs.
"""

import importlib.util
import json
from collections import defaultdict

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from graphsim.export.onnx_export import EXPORT_CHECK_ATOL, export_onnx
from graphsim.export.saturation import saturation_prone_weights
from graphsim.runtime.apps import cli
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.mcap_log import iter_tracks, read_map
from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.runtime.preprocessing.inputs import INPUT_NAMES, OUTPUT_NAME, ModelMetadata
from graphsim.runtime.preprocessing.preprocessor import Preprocessor
from graphsim.runtime.preprocessing.tracks import frame_from_proto
from graphsim.train.fit.checkpoint import load_checkpoint, save_checkpoint
from graphsim.train.models.config import ModelConfig, ModelKind
from graphsim.train.models.registry import build_model, fit_input_normalization

from . import scene
from .int8_checks import first_layer_avx2_vs_exact

torch.set_num_threads(1)


HAS_SUMO = importlib.util.find_spec("libsumo") is not None


def _sumo_log(out_dir):
    """One 20 s SUMO scene with one ego, through the real simulator CLI."""
    args = ["sim", "--out", str(out_dir), "--scenes", "1", "--duration", "20", "--egos", "1", "--seed", "0"]
    assert cli.main([*args, "--no-progress"]) == 0
    (log,) = sorted((out_dir / "logs").glob("*.mcap"))
    return read_map(log), list(iter_tracks(log))


@pytest.fixture(scope="module")
def windows(tmp_path_factory):
    if HAS_SUMO:
        lane_map, messages = _sumo_log(tmp_path_factory.mktemp("sim"))
        stride = 3  # ~1400 target windows from the 20 s log
    else:
        lane_map, messages = scene.lane_map(), scene.frames(num_frames=60, seed=3)
        stride = 1
    frames = [frame_from_proto(m) for m in messages]
    pre = Preprocessor(lane_map, PreprocessConfig())
    out = [pre.prepare_frames(frames[i : i + 5]) for i in range(0, len(frames) - 4, stride)]
    return [w for w in out if w.num_targets > 0]


def _trained_like(model, windows):
    """Realistic buffers: fitted input normalisation and BatchNorm running statistics from real
    windows, and a classifier rescaled so probabilities spread over (0, 1)."""
    fit_input_normalization(model, windows)
    batches = [[torch.from_numpy(x) for x in w.feeds().values()] for w in windows[:20]]
    model.train()
    with torch.no_grad():
        for batch in batches:
            model(*batch)
        model.eval()
        logits = torch.cat([model.logits(*batch) for batch in batches])
        gain = 2.0 / logits.std()  # logits ~ N(0, 2²) on these windows
        model.classifier.weight.mul_(gain)
        model.classifier.bias.copy_((model.classifier.bias - logits.mean()) * gain)
    return model


@pytest.fixture(scope="module")
def exported(windows, tmp_path_factory):
    torch.manual_seed(0)
    run = tmp_path_factory.mktemp("run")
    model = _trained_like(build_model(ModelConfig(), PreprocessConfig()), windows)
    save_checkpoint(run, model, ModelConfig(), PreprocessConfig(), 0.42, "hash123", "graphsim-test", {"f1": 0.5})
    out = run / "model.onnx"
    assert cli.main(["export", str(run), "-o", str(out)]) == 0
    return run, out


def test_cli_writes_a_checked_onnx_model_with_metadata(exported, capsys):
    run, path = exported
    proto = onnx.load(str(path))
    onnx.checker.check_model(proto, full_check=True)
    assert max(o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")) >= 17
    assert [i.name for i in proto.graph.input] == list(INPUT_NAMES)
    assert [o.name for o in proto.graph.output] == [OUTPUT_NAME]
    dims = {i.name: [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim] for i in proto.graph.input}
    assert dims == {
        "nodes": ["P", 5, "N", 35],
        "adjacency": ["P", 5, "N", "N"],
        "node_mask": ["P", "N"],
        "ped_dynamics": ["P", 5, 4],
        "ego_dynamics": ["P", 5, 4],
    }
    props = {p.key: p.value for p in proto.metadata_props}
    meta = ModelMetadata.from_props(props, str(path))
    _, expected = load_checkpoint(run)
    assert meta == expected
    assert meta.threshold == pytest.approx(0.42) and meta.training_data_hash == "hash123"
    assert json.loads(props["graphsim.inputs"])["nodes"] == ["P", 5, "N", 35]
    assert json.loads(props["graphsim.model_config"])["kind"] == "graphsim"
    # no stack traces with this checkout's paths: the same weights export the same bytes anywhere
    assert not [p for n in proto.graph.node for p in n.metadata_props if p.key.startswith(("pkg.", "namespace"))]


def test_export_folds_batch_norm_and_runs_the_target_layer_as_gemms(exported):
    _, path = exported
    graph = onnx.load(str(path)).graph
    producers = {out: node.op_type for node in graph.node for out in node.output}
    # BatchNorm folded: no per-channel Mul right after a convolution
    assert not [n for n in graph.node if n.op_type == "Mul" and any(producers.get(i) == "Conv" for i in n.input)]
    # only the first (all-node) layer's three convolutions remain; the target layer is MatMuls
    assert sum(n.op_type == "Conv" for n in graph.node) == 3
    assert sum(n.op_type == "MatMul" for n in graph.node) >= 3
    # the four single-slope PReLUs run as LeakyRelu; aggregations are MatMuls, not Einsum
    assert sum(n.op_type == "LeakyRelu" for n in graph.node) == 4
    assert not [n for n in graph.node if n.op_type in ("PRelu", "Einsum")]
    # the exporter's LSTM weight reordering is precomputed: no Slice reads an initializer
    initializers = {i.name for i in graph.initializer}
    assert not [n for n in graph.node if n.op_type == "Slice" and n.input[0] in initializers]


def test_onnxruntime_agrees_with_torch_on_real_windows_padded_and_unpadded(windows, exported):
    run, path = exported
    model, _ = load_checkpoint(run)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    padded_targets = 0
    by_real_nodes = defaultdict(list)  # real node count -> [(feeds of one unpadded target, padded prob)]
    probs = []
    for w in windows:
        feeds = w.feeds()
        got = session.run([OUTPUT_NAME], feeds)[0]
        with torch.no_grad():
            want = model(*(torch.from_numpy(x) for x in feeds.values())).numpy()
        # fp32 rounding, not the CPU: each dot product (K ≤ 1536) rounds by ~sqrt(K) · 6e-8 relative on any
        # ISA's reduction order, a few 1e-6 on the logit after the layers, and |Δp| ≤ |Δz| / 4 (σ' ≤ 1/4)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
        probs.append(want)
        real = w.node_mask.sum(axis=1).astype(int)
        padded_targets += int((real < w.node_mask.shape[1]).sum())
        for i, n in enumerate(real):
            assert np.all(w.node_mask[i, :n] == 1)  # real nodes come first: unpadding is a prefix
            one = {
                "nodes": w.nodes[i : i + 1, :, :n],
                "adjacency": w.adjacency[i : i + 1, :, :n, :n],
                "node_mask": w.node_mask[i : i + 1, :n],
                "ped_dynamics": w.ped_dynamics[i : i + 1],
                "ego_dynamics": w.ego_dynamics[i : i + 1],
            }
            by_real_nodes[n].append((one, got[i]))
    probs = np.concatenate(probs)
    assert len(probs) >= 1000 and padded_targets >= 500
    assert probs.std() > 0.05  # the comparison is not between near-constant outputs
    unpadded = 0
    for items in by_real_nodes.values():
        feeds = {k: np.concatenate([one[k] for one, _ in items]) for k in INPUT_NAMES}
        got = session.run([OUTPUT_NAME], feeds)[0]
        with torch.no_grad():
            want = model(*(torch.from_numpy(feeds[k]) for k in INPUT_NAMES)).numpy()
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
        np.testing.assert_allclose(got, [p for _, p in items], rtol=0, atol=1e-5)  # padding changed nothing
        unpadded += len(items)
    assert unpadded >= 1000


def test_sf_gru_export_keeps_every_input(windows, tmp_path):
    config = ModelConfig(kind=ModelKind.SF_GRU, gru_hidden_size=16)
    model = _trained_like(build_model(config, PreprocessConfig()), windows)
    meta = ModelMetadata(model_id="sfgru", preprocess=PreprocessConfig(), model_config={"kind": "sf_gru"})
    path = export_onnx(model, meta, tmp_path / "sf.onnx")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == list(INPUT_NAMES)
    w = windows[5]
    with torch.no_grad():
        want = model(*(torch.from_numpy(x) for x in w.feeds().values())).numpy()
    np.testing.assert_allclose(session.run(None, w.feeds())[0], want, rtol=0, atol=EXPORT_CHECK_ATOL)


def test_bad_runs_are_refused_with_the_file_named(tmp_path, capsys):
    assert cli.main(["export", str(tmp_path), "-o", str(tmp_path / "m.onnx")]) == 2
    assert "checkpoint" in capsys.readouterr().err
    bad = tmp_path / "checkpoint.pt"
    torch.save({"model_config": {}, "state_dict": {}}, bad)
    with pytest.raises(GraphsimInputError, match="preprocess_config"):
        load_checkpoint(tmp_path)
    model = build_model(ModelConfig(lstm_hidden_size=8), PreprocessConfig())
    save_checkpoint(tmp_path, model, ModelConfig(), PreprocessConfig(), 0.5, "h", "m")
    with pytest.raises(GraphsimInputError, match="state_dict does not match"):
        load_checkpoint(bad)
    # a checkpoint written before the input sizes were derived, whose stored width disagrees
    save_checkpoint(tmp_path, model, ModelConfig(lstm_hidden_size=8), PreprocessConfig(), 0.5, "h", "m")
    payload = torch.load(bad, weights_only=True)
    payload["model_config"]["num_node_features"] = 2
    torch.save(payload, bad)
    with pytest.raises(GraphsimInputError, match=r"checkpoint\.pt: model_config\.num_node_features=2"):
        load_checkpoint(bad)
    assert not (tmp_path / "m.onnx").exists()
    meta = ModelMetadata(model_id="m", preprocess=PreprocessConfig())
    with pytest.raises(GraphsimInputError, match="opset"):
        export_onnx(model, meta, tmp_path / "m.onnx", opset=16)


def test_bench_inference_reports_both_backends(exported):
    from graphsim.tools.bench.torch_compare import bench_inference

    run, path = exported
    model, meta = load_checkpoint(run)
    report = bench_inference(model, meta, path, batch_sizes=(1, 3), nodes=6, repeats=3)
    assert report["onnx_file_bytes"] == path.stat().st_size
    assert set(report["latency"]) == {"1", "3"}
    for row in report["latency"].values():
        for backend in ("torch", "onnxruntime"):
            assert 0 < row[backend]["median_ms"] <= row[backend]["p99_ms"]
            assert row[backend]["cpu_median_ms"] > 0
    assert report["max_abs_diff"] <= 1e-5
    json.dumps(report)


def test_compare_onnx_cpu_times_every_model_on_the_same_inputs(exported):
    from graphsim.tools.bench.torch_compare import compare_onnx_cpu

    run, path = exported
    _, meta = load_checkpoint(run)
    copy = path.with_name("copy.onnx")
    copy.write_bytes(path.read_bytes())
    model, _ = load_checkpoint(run)
    report = compare_onnx_cpu([path, copy], meta, targets=2, nodes=5, repeats=3, torch_model=model)
    assert list(report["models"]) == [str(path), str(copy)]
    assert report["torch_eager"]["cpu_median_ms"] > 0
    assert report["models"][str(copy)]["speedup_over_torch"] > 0
    assert (report["targets"], report["nodes"], report["repeats"]) == (2, 5, 3)
    row = report["models"][str(path)]
    assert 0 < row["median_ms"] <= row["p99_ms"] and row["cpu_median_ms"] > 0
    json.dumps(report)
    with pytest.raises(GraphsimInputError, match="duplicate"):
        compare_onnx_cpu([path, path], meta)


def test_int8_export_is_quantised_keeps_the_metadata_and_stays_close_to_fp32(windows, exported, tmp_path, capsys):
    import dataclasses
    from collections import Counter

    from graphsim.export.quantize import INT8_SUFFIX, quantize_int8

    run, path = exported
    calibration, held_out = windows[0:40:2], windows[1:40:2]
    out, int8_metadata, calibration_diff = quantize_int8(path, tmp_path / "int8.onnx", [w.feeds() for w in calibration])
    proto = onnx.load(str(out))
    ops = Counter(n.op_type for n in proto.graph.node)
    assert ops["DynamicQuantizeLSTM"] == 3 and ops["LSTM"] == 0
    assert ops["QuantizeLinear"] > 0 and ops["DequantizeLinear"] > 0
    int8_weights = [i for i in proto.graph.initializer if i.data_type == onnx.TensorProto.INT8]
    assert sum(int(np.prod(i.dims)) for i in int8_weights) > 1_000_000  # the paper model's ~1.4 M weights
    assert out.stat().st_size < path.stat().st_size / 2
    # exact on every ISA: no weight can saturate AVX2's int16 pair sums, and emulating them changes nothing
    assert saturation_prone_weights(proto) == []
    (avx2, exact), _, top = first_layer_avx2_vs_exact(proto, [w.feeds() for w in calibration], rows=None)
    assert top >= 250 and np.array_equal(
        avx2, exact
    )  # activations at the top of the uint8 range, where pairs could saturate
    _, fp32_meta = load_checkpoint(run)
    meta = ModelMetadata.from_props({p.key: p.value for p in proto.metadata_props}, str(out))
    assert meta == int8_metadata == dataclasses.replace(fp32_meta, model_id=fp32_meta.model_id + INT8_SUFFIX)
    sessions = [ort.InferenceSession(str(p), providers=["CPUExecutionProvider"]) for p in (path, out)]
    diffs = np.concatenate(
        [np.abs(sessions[0].run(None, w.feeds())[0] - sessions[1].run(None, w.feeds())[0]) for w in held_out]
    )
    # Really quantised, and close on windows it was not calibrated on. The integers are exact on every ISA
    # (checked above), so these bounds are on quantisation error, the same on every CPU up to fp32 rounding
    # (1e-6): 7-bit weights (step max|w| / 64) on a model whose logits spread N(0, 2²), steeper than the
    # paper-architecture model's (its test-split mean |Δp| was 0.006: git show a54f9b9:docs/history/results-2026-12.md);
    # σ' ≤ 1/4 bounds |Δp| by |Δz| / 4.
    assert 0 < calibration_diff < 0.25 and 0 < diffs.max() < 0.25 and diffs.mean() < 0.05
    with pytest.raises(GraphsimInputError, match="calibration"):
        quantize_int8(path, tmp_path / "none.onnx", [])
    assert not (tmp_path / "none.onnx").exists()
    assert cli.main(["export", str(run), "-o", str(tmp_path / "cli.onnx"), "--precision", "int8"]) == 2
    assert "--calibration-data" in capsys.readouterr().err


@pytest.fixture(scope="module")
def labelled_logs(tmp_path_factory):
    """Two small labelled logs (no manifest: the train split) and a prepared-window cache, shared by
    the int8 CLI tests."""
    from tests.train.synth import write_dataset

    root = tmp_path_factory.mktemp("labelled")
    return write_dataset(root / "data", num_logs=2, num_pedestrians=4, seed=0), root / "cache"


def _float_weighted_products_before_the_lstms(proto):
    """Conv / MatMul nodes upstream of the (dynamically quantised) LSTMs whose weight is a float initializer."""
    floats = {i.name for i in proto.graph.initializer if i.data_type == onnx.TensorProto.FLOAT}
    after, names = set(), []
    for node in proto.graph.node:
        if node.op_type == "DynamicQuantizeLSTM" or any(i in after for i in node.input):
            after.update(node.output)
        elif node.op_type in ("Conv", "MatMul") and len(node.input) > 1 and node.input[1] in floats:
            names.append(node.name)
    return names


def test_int8_keeps_the_products_reading_the_input_features_fp32_unless_asked(exported):
    """By default the weighted products with no weighted product upstream (the first layer's, which read
    the 35 input features under one uint8 scale) stay fp32; ``Int8InputLayer.INT8`` quantises them too."""
    from graphsim.export.quantize import Int8InputLayer, _nodes_to_quantize

    model = onnx.load(str(exported[1]))
    weights = {i.name for i in model.graph.initializer}
    producer = {out: node for node in model.graph.node for out in node.output}

    def weighted(node):
        return node.op_type in ("Conv", "MatMul") and len(node.input) > 1 and node.input[1] in weights

    def has_weighted_ancestor(node):
        todo, seen = list(node.input), set()
        while todo:
            up = producer.get(todo.pop())
            if up is None or up.name in seen:
                continue
            seen.add(up.name)
            if weighted(up):
                return True
            todo.extend(up.input)
        return False

    kept_fp32, _ = _nodes_to_quantize(model)
    all_int8, _ = _nodes_to_quantize(model, Int8InputLayer.INT8)
    by_name = {n.name: n for n in model.graph.node}
    first = set(all_int8) - set(kept_fp32)
    assert first and set(kept_fp32) < set(all_int8)
    assert all(weighted(by_name[n]) and not has_weighted_ancestor(by_name[n]) for n in first)
    assert all(has_weighted_ancestor(by_name[n]) for n in kept_fp32 if weighted(by_name[n]))


def test_cli_int8_export_calibrates_on_labelled_logs(exported, labelled_logs, tmp_path, capsys):
    run, _ = exported
    data, cache = labelled_logs
    out = tmp_path / "int8.onnx"
    args = ["export", str(run), "-o", str(out), "--precision", "int8", "--calibration-data", str(data)]
    assert cli.main([*args, "--cache-dir", str(cache)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["precision"] == "int8" and summary["model_id"] == "graphsim-test-int8"
    assert 0 < summary["calibration_max_abs_diff_vs_fp32"] < 0.2
    assert summary["int8_form"] == "u8s8-7bit" and summary["saturation_prone_weights"] == 0
    assert summary["int8_input_layer"] == "fp32"
    assert saturation_prone_weights(onnx.load(str(out))) == []
    assert _float_weighted_products_before_the_lstms(onnx.load(str(out)))  # the first layer's
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == list(INPUT_NAMES)
    assert not out.with_name(out.name + ".partial").exists()


def test_cli_quantises_an_exported_fp32_onnx_without_its_training_run(exported, labelled_logs, tmp_path, capsys):
    _, fp32 = exported
    data, cache = labelled_logs
    out = tmp_path / "from-onnx-int8.onnx"
    args = ["export", str(fp32), "-o", str(out), "--precision", "int8", "--calibration-data", str(data)]
    assert cli.main([*args, "--cache-dir", str(cache), "--int8-input-layer", "int8"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["model_id"] == "graphsim-test-int8" and summary["saturation_prone_weights"] == 0
    assert summary["int8_input_layer"] == "int8"
    assert _float_weighted_products_before_the_lstms(onnx.load(str(out))) == []  # every st-gcn product quantised
    assert 0 < summary["calibration_max_abs_diff_vs_fp32"] < 0.25  # as the checkpoint path's bound above
    meta = ModelMetadata.from_props({p.key: p.value for p in onnx.load(str(out)).metadata_props})
    assert meta.preprocess == load_checkpoint(exported[0])[1].preprocess
    # an fp32 .onnx only quantises, and an int8 model is not quantised twice
    assert cli.main(["export", str(fp32), "-o", str(tmp_path / "again.onnx")]) == 2
    assert "already an ONNX model" in capsys.readouterr().err
    again = ["export", str(out), "-o", str(tmp_path / "twice.onnx"), "--precision", "int8", "--calibration-data"]
    assert cli.main([*again, str(data), "--cache-dir", str(cache)]) == 2
    assert "already quantised" in capsys.readouterr().err
    assert not (tmp_path / "twice.onnx").exists() and not (tmp_path / "again.onnx").exists()


def test_calibration_is_folded_into_the_graph_recorded_and_kept_by_int8(windows, exported, tmp_path):
    from graphsim.export.quantize import quantize_int8
    from graphsim.runtime.preprocessing.inputs import CALIBRATION_KEY
    from graphsim.train.fit.calibration import Calibration, LogitCalibration
    from graphsim.train.models.calibrated import CalibratedModel

    network, _ = load_checkpoint(exported[0])  # the uncalibrated network of the fp32 export
    calibration = LogitCalibration(Calibration.LOGISTIC, scale=0.4, bias=-1.3, windows=120, positive_rate=0.2)
    run = tmp_path / "run"
    save_checkpoint(run, network, ModelConfig(), PreprocessConfig(), 0.3, "h", "calibrated", calibration=calibration)
    loaded, _ = load_checkpoint(run)
    assert isinstance(loaded, CalibratedModel) and (loaded.scale, loaded.bias) == (0.4, -1.3)
    out = tmp_path / "calibrated.onnx"
    assert cli.main(["export", str(run), "-o", str(out)]) == 0
    props = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert LogitCalibration.from_json_dict(json.loads(props[CALIBRATION_KEY]), str(out)) == calibration
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    got, want, raw = [], [], []
    with torch.no_grad():
        for w in windows[:40]:
            got.append(session.run([OUTPUT_NAME], w.feeds())[0])
            z = network.logits(*(torch.from_numpy(x) for x in w.feeds().values())).double().numpy()
            want.append(calibration.probabilities(z))
            raw.append(1 / (1 + np.exp(-z)))
    got, want, raw = np.concatenate(got), np.concatenate(want), np.concatenate(raw)
    # float32 graph against float64 numpy of the torch logits: fp32 rounding, the export check's bound
    np.testing.assert_allclose(got, want, atol=EXPORT_CHECK_ATOL, rtol=0)
    assert np.abs(got - raw).max() > 0.1  # the map really is in the graph
    int8, _, _ = quantize_int8(out, tmp_path / "int8.onnx", [w.feeds() for w in windows[:6]])
    int8_props = {p.key: p.value for p in onnx.load(str(int8)).metadata_props}
    assert int8_props[CALIBRATION_KEY] == props[CALIBRATION_KEY]
    # the same network's uncalibrated export records calibration none
    plain = {p.key: p.value for p in onnx.load(str(exported[1])).metadata_props}
    assert LogitCalibration.from_json_dict(json.loads(plain[CALIBRATION_KEY]), "plain").is_identity
