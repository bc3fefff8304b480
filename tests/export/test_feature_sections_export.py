"""A model with node-feature sections switched off (``feature_sections_off``) goes through its
checkpoint to ONNX with the full 35-column input, and the exported graph ignores the switched-off columns."""

import numpy as np
import onnx
import onnxruntime as ort
import torch

from graphsim.export.onnx_export import export_run
from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.runtime.preprocessing.preprocessor import FeatureSection, Preprocessor
from graphsim.runtime.preprocessing.tracks import frame_from_proto
from graphsim.train.fit.checkpoint import save_checkpoint
from graphsim.train.models.config import ModelConfig
from graphsim.train.models.registry import build_model

from . import scene
from .test_onnx_export import _trained_like

torch.set_num_threads(1)


def test_switched_off_sections_cannot_influence_the_exported_model(tmp_path):
    pre_cfg = PreprocessConfig()
    frames = [frame_from_proto(m) for m in scene.frames(num_frames=30, seed=3)]
    pre = Preprocessor(scene.lane_map(), pre_cfg)
    windows = [w for w in (pre.prepare_frames(frames[i : i + 5]) for i in range(len(frames) - 4)) if w.num_targets]
    off = (FeatureSection.EGO, FeatureSection.VEHICLE)
    config = ModelConfig(
        gcn_hidden_channels=16, embedding_dim=32, lstm_hidden_size=16, attention_dim=16, feature_sections_off=off
    )
    torch.manual_seed(0)
    model = _trained_like(build_model(config, pre_cfg), windows)
    save_checkpoint(tmp_path, model, config, pre_cfg, 0.5, "h", "sections-off")
    path, metadata = export_run(tmp_path, tmp_path / "model.onnx")  # through the checkpoint, as shipped
    assert metadata.model_config["feature_sections_off"] == ["ego", "vehicle"]
    nodes_input = next(i for i in onnx.load(str(path)).graph.input if i.name == "nodes")
    assert [d.dim_param or d.dim_value for d in nodes_input.type.tensor_type.shape.dim] == ["P", 5, "N", 35]
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feeds = max(windows, key=lambda w: w.num_targets).feeds()
    reference = session.run(None, feeds)[0]
    with torch.no_grad():
        torch_out = model(*(torch.from_numpy(v) for v in feeds.values())).numpy()
    np.testing.assert_allclose(reference, torch_out, atol=1e-5)
    dropped = [c for s in off for c in s.columns]
    noisy = feeds["nodes"].copy()
    noisy[..., dropped] = np.random.default_rng(0).normal(0, 1e6, noisy[..., dropped].shape)
    np.testing.assert_array_equal(session.run(None, dict(feeds, nodes=noisy))[0], reference)
    kept = feeds["nodes"].copy()
    kept[..., FeatureSection.PEDESTRIAN.columns.start + 2] += 0.5  # x offset of pedestrian nodes
    assert np.abs(session.run(None, dict(feeds, nodes=kept))[0] - reference).max() > 1e-5
