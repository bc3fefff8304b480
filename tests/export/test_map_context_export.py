"""A model with the target's full map context (``target_map_context: kerb_crosswalk_ego_path``, a superset of
the shipped ``kerb_crosswalk``, whose own shipped model the invariance tests run) exports to ONNX, runs in the
runtime's per-vehicle predictor, and stays invariant under rigid motions of the world."""

import dataclasses

import numpy as np
import onnx
import torch

from graphsim.export.onnx_export import export_run
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.preprocessing.config import FeatureFrame, TargetMapContext, map_context_columns
from graphsim.runtime.preprocessing.preprocessor import Preprocessor
from graphsim.runtime.preprocessing.tracks import frame_from_proto
from graphsim.train.fit.checkpoint import save_checkpoint
from graphsim.train.models.config import ModelConfig
from graphsim.train.models.registry import build_model

from .test_invariance import _assert_same, _config, _moved, _predict, _random_motion, demo  # noqa: F401
from .test_onnx_export import _trained_like

torch.set_num_threads(1)


def test_a_map_context_model_exports_runs_and_is_invariant(demo, tmp_path):  # noqa: F811
    lane_map, messages = demo
    context = TargetMapContext.KERB_CROSSWALK_EGO_PATH
    pre_cfg = dataclasses.replace(_config(FeatureFrame.EGO_HEADING), target_map_context=context)
    q = 35 + map_context_columns(context)
    frames = [frame_from_proto(m) for m in messages]
    pre = Preprocessor(lane_map, pre_cfg)
    windows = [
        w for w in (pre.prepare_frames(frames[i : i + 5]) for i in range(0, len(frames) - 4, 2)) if w.num_targets
    ]
    assert windows[0].nodes.shape[-1] == q
    torch.manual_seed(0)
    model_config = ModelConfig(gcn_hidden_channels=16, embedding_dim=32, lstm_hidden_size=16, attention_dim=16)
    model = _trained_like(build_model(model_config, pre_cfg), windows)
    save_checkpoint(tmp_path, model, model_config, pre_cfg, 0.5, "h", "map-context")
    path, metadata = export_run(tmp_path, tmp_path / "model.onnx")
    assert metadata.preprocess.target_map_context is context
    nodes = next(i for i in onnx.load(str(path)).graph.input if i.name == "nodes")
    assert [d.dim_param or d.dim_value for d in nodes.type.tensor_type.shape.dim] == ["P", 5, "N", q]
    predictor = Predictor(path)
    assert predictor.metadata.preprocess == pre_cfg
    reference = _predict(predictor, lane_map, messages)
    rng = np.random.default_rng(3)
    _assert_same(reference, _predict(predictor, *_moved(lane_map, messages, _random_motion(rng))))
    # the context reaches the output: the same windows without it give other probabilities
    w = windows[0]
    feeds = w.feeds()
    blank = dict(feeds, nodes=np.concatenate([feeds["nodes"][..., :35], np.zeros_like(feeds["nodes"][..., 35:])], -1))
    with torch.no_grad():
        a = model(*(torch.from_numpy(v) for v in feeds.values()))
        b = model(*(torch.from_numpy(v) for v in blank.values()))
    assert (a - b).abs().max() > 1e-4
