"""Metamorphic tests of the runtime (numpy preprocessing + onnxruntime): what a prediction must not
depend on.

The world of the bundled demo log (a real SUMO scene: tracks, ego and lane map) is moved by random
rigid motions, its track ids renamed and its objects reordered, and run through the runtime's
per-vehicle predictor (``VehicleState``, the path ``graphsim annotate`` and the stream use).

Tolerances, from float32 arithmetic: every input is computed in float64 from float64 coordinates
(moving a world of ~1e4 m costs ~1e-12 m) and rounded to float32 once, except the adjacency's
float32 normalisation (degree sums of <= 48 terms, a square root, two products: a few ulps). Two
runs therefore agree to a few float32 ulps; ``INPUT_ULPS`` = 16 ulps of max(|v|, 1) leaves margin
and is ~1e5 times smaller than what a frame-dependent input changes by. The network's float32
arithmetic turns input differences of a few ulps into ~1e-6 of probability; ``PROB_ATOL`` = 1e-5.
"""

import dataclasses
import importlib.resources
import math

import numpy as np
import onnx
import pytest
import torch

from graphsim.export.onnx_export import export_run
from graphsim.runtime.inference.predictor import Predictor, shipped_model_path
from graphsim.runtime.inference.state import VehicleState, predictions_by_track
from graphsim.runtime.io.mcap_log import iter_tracks, read_map
from graphsim.runtime.preprocessing.config import DynamicsFrame, FeatureFrame, PreprocessConfig
from graphsim.runtime.preprocessing.preprocessor import Preprocessor
from graphsim.runtime.preprocessing.rigid import RigidMotion, move_lane_map, move_tracks
from graphsim.runtime.preprocessing.tracks import frame_from_proto
from graphsim.runtime.proto import pb
from graphsim.train.fit.checkpoint import save_checkpoint
from graphsim.train.models.config import ModelConfig
from graphsim.train.models.registry import build_model

from .test_onnx_export import _trained_like

torch.set_num_threads(1)

INPUT_ULPS = 16 * 2.0**-24
PROB_ATOL = 1e-5
NUM_FRAMES = 30
HEADING_FRAMES = (FeatureFrame.TARGET_HEADING, FeatureFrame.EGO_HEADING)


@pytest.fixture(scope="module")
def demo():
    path = importlib.resources.files("graphsim.runtime") / "data/demo.mcap"
    messages = list(iter_tracks(path))
    # from the middle of the log, where most pedestrians have a full window
    return read_map(path), messages[60 : 60 + NUM_FRAMES]


def _config(frame: FeatureFrame) -> PreprocessConfig:
    return PreprocessConfig(dynamics_frame=DynamicsFrame.TARGET_RELATIVE, feature_frame=frame)


@pytest.fixture(scope="module")
def models(demo, tmp_path_factory):
    """A small Graph-SIM with realistic buffers, exported to ONNX once; one copy per feature frame
    differs only in the preprocessing config of its metadata (the graph is the same)."""
    lane_map, messages = demo
    frames = [frame_from_proto(m) for m in messages]
    pre = Preprocessor(lane_map, _config(FeatureFrame.EGO_HEADING))
    windows = [pre.prepare_frames(frames[i : i + 5]) for i in range(0, len(frames) - 4, 2)]
    torch.manual_seed(0)
    model_config = ModelConfig(gcn_hidden_channels=16, embedding_dim=32, lstm_hidden_size=16, attention_dim=16)
    model = _trained_like(
        build_model(model_config, _config(FeatureFrame.EGO_HEADING)), [w for w in windows if w.num_targets]
    )
    run = tmp_path_factory.mktemp("run")
    save_checkpoint(run, model, model_config, _config(FeatureFrame.EGO_HEADING), 0.5, "h", "invariance")
    path, metadata = export_run(run, run / "model.onnx")
    out = {}
    for frame in HEADING_FRAMES:
        proto = onnx.load(str(path))
        props = dataclasses.replace(metadata, preprocess=_config(frame)).to_props()
        del proto.metadata_props[:]
        onnx.helper.set_model_props(proto, props)
        onnx.save(proto, str(run / f"{frame.value}.onnx"))
        out[frame] = Predictor(run / f"{frame.value}.onnx")
    return out


def _predict(predictor: Predictor, lane_map: pb.LaneMap, messages) -> dict[tuple[int, str], float]:
    state = VehicleState(predictor, lane_map)
    out = {}
    for k, msg in enumerate(messages):
        for tid, p in predictions_by_track(state.update(msg)).items():
            out[(k, tid)] = p
    return out


def _moved(lane_map, messages, motion: RigidMotion):
    return move_lane_map(lane_map, motion), [move_tracks(m, motion) for m in messages]


def _renamed_and_shuffled(messages, seed: int):
    """Track ids renamed by one random bijection (the ego too) and each frame's objects shuffled."""
    rng = np.random.default_rng(seed)
    ids = sorted({o.track_id for m in messages for o in m.objects} | {m.ego.track_id for m in messages})
    new = dict(zip(ids, (f"t{i:04d}" for i in rng.permutation(len(ids))), strict=True))
    out = []
    for m in messages:
        objs = list(m.objects)
        order = rng.permutation(len(objs))
        msg = pb.TrackedObjects(timestamp_ns=m.timestamp_ns, frame_id=m.frame_id, ego=m.ego)
        msg.ego.track_id = new[m.ego.track_id]
        for i in order:
            obj = msg.objects.add()
            obj.CopyFrom(objs[i])
            obj.track_id = new[objs[i].track_id]
        out.append(msg)
    return out, new


def _assert_same(a: dict, b: dict):
    assert a.keys() == b.keys() and len(a) > 100
    diff = np.array([abs(a[k] - b[k]) for k in a])
    assert diff.max() <= PROB_ATOL, f"max |Δp| {diff.max():.3g} over {len(diff)} predictions"


def _random_motion(rng: np.random.Generator, mirror: bool = False) -> RigidMotion:
    return RigidMotion(
        angle_rad=float(rng.uniform(0, 2 * math.pi)),
        tx_m=float(rng.uniform(-5000, 5000)),
        ty_m=float(rng.uniform(-5000, 5000)),
        mirror=mirror,
    )


@pytest.mark.parametrize("frame", HEADING_FRAMES, ids=lambda f: f.value)
def test_heading_frames_give_the_same_probabilities_in_a_randomly_moved_world(demo, models, frame):
    lane_map, messages = demo
    reference = _predict(models[frame], lane_map, messages)
    rng = np.random.default_rng(14)
    for _ in range(2):
        _assert_same(reference, _predict(models[frame], *_moved(lane_map, messages, _random_motion(rng))))


@pytest.mark.parametrize("frame", HEADING_FRAMES, ids=lambda f: f.value)
def test_heading_frames_ignore_translation_track_ids_and_object_order(demo, models, frame):
    lane_map, messages = demo
    reference = _predict(models[frame], lane_map, messages)
    shifted = _predict(models[frame], *_moved(lane_map, messages, RigidMotion(tx_m=-3817.25, ty_m=6021.5)))
    _assert_same(reference, shifted)
    renamed, new_id = _renamed_and_shuffled(messages, seed=3)
    got = _predict(models[frame], lane_map, renamed)
    _assert_same({(k, new_id[tid]): p for (k, tid), p in reference.items()}, got)


def test_the_shipped_default_model_gives_the_same_probabilities_in_a_randomly_moved_world(demo):
    lane_map, messages = demo
    shipped = Predictor(shipped_model_path("default"))
    assert shipped.metadata.preprocess.feature_frame is FeatureFrame.EGO_HEADING
    reference = _predict(shipped, lane_map, messages)
    _assert_same(reference, _predict(shipped, *_moved(lane_map, messages, _random_motion(np.random.default_rng(21)))))
    renamed, new_id = _renamed_and_shuffled(messages, seed=5)
    _assert_same({(k, new_id[t]): p for (k, t), p in reference.items()}, _predict(shipped, lane_map, renamed))


def test_the_shipped_paper_model_ignores_translation_track_ids_and_object_order(demo):
    """The paper's map-axes frame: translation and naming invariant; its rotation dependence is
    measured by ``python -m graphsim.train.eval.generalisation`` (docs/results.md), not asserted."""
    lane_map, messages = demo
    paper = Predictor(shipped_model_path("paper"))
    assert paper.metadata.preprocess.feature_frame is FeatureFrame.MAP
    reference = _predict(paper, lane_map, messages)
    _assert_same(reference, _predict(paper, *_moved(lane_map, messages, RigidMotion(tx_m=2500.0, ty_m=-1250.0))))
    renamed, new_id = _renamed_and_shuffled(messages, seed=5)
    _assert_same({(k, new_id[t]): p for (k, t), p in reference.items()}, _predict(paper, lane_map, renamed))


def _window_inputs(lane_map, messages, cfg):
    frames = [frame_from_proto(m) for m in messages]
    pre = Preprocessor(lane_map, cfg)
    return [pre.prepare_frames(frames[i : i + 5]) for i in range(0, len(frames) - 4, 5)]


def _assert_inputs_close(a, b, negate_y: bool = False):
    """Equal inputs (to INPUT_ULPS); with ``negate_y`` the lateral components of b change sign."""
    sign_xy = np.array([1.0, -1.0]) if negate_y else np.ones(2)
    sign_dyn = np.array([1.0, -1.0, 1.0, -1.0]) if negate_y else np.ones(4)
    compared = 0
    for ga, gb in zip(a, b, strict=True):
        assert ga.target_track_ids == gb.target_track_ids
        assert ga.node_track_ids == gb.node_track_ids
        for name in ("adjacency", "node_mask"):
            np.testing.assert_allclose(getattr(gb, name), getattr(ga, name), rtol=INPUT_ULPS, atol=INPUT_ULPS)
        nb = gb.nodes.copy()
        for section in range(5):
            nb[..., section * 7 + 2 : section * 7 + 4] *= sign_xy
        np.testing.assert_allclose(nb, ga.nodes, rtol=INPUT_ULPS, atol=INPUT_ULPS)
        for name in ("ped_dynamics", "ego_dynamics"):
            got = getattr(gb, name) * sign_dyn
            np.testing.assert_allclose(got, getattr(ga, name), rtol=INPUT_ULPS, atol=INPUT_ULPS)
        compared += ga.num_targets
    assert compared > 50


@pytest.mark.parametrize("frame", HEADING_FRAMES, ids=lambda f: f.value)
def test_heading_frame_inputs_are_unchanged_by_a_random_rotation(demo, frame):
    lane_map, messages = demo
    cfg = _config(frame)
    reference = _window_inputs(lane_map, messages, cfg)
    rng = np.random.default_rng(7)
    for _ in range(2):
        _assert_inputs_close(reference, _window_inputs(*_moved(lane_map, messages, _random_motion(rng)), cfg))


@pytest.mark.parametrize("frame", HEADING_FRAMES, ids=lambda f: f.value)
def test_a_mirror_image_flips_every_lateral_input_of_a_heading_frame(demo, frame):
    """Left- instead of right-hand traffic: the graph is the same, each lateral offset and velocity
    changes sign. The model is not told the two worlds are one (the traffic side matters)."""
    lane_map, messages = demo
    cfg = _config(frame)
    reference = _window_inputs(lane_map, messages, cfg)
    mirrored = _window_inputs(*_moved(lane_map, messages, _random_motion(np.random.default_rng(9), mirror=True)), cfg)
    _assert_inputs_close(reference, mirrored, negate_y=True)


def test_the_paper_frame_turns_its_offsets_and_velocities_with_the_world(demo):
    """Map axes (the paper's literal frame): a rotation by a turns every unclipped node offset and
    every dynamics vector by a — the inputs depend on the world's orientation."""
    lane_map, messages = demo
    cfg = _config(FeatureFrame.MAP)
    angle = 1.1
    reference = _window_inputs(lane_map, messages, cfg)
    rotated = _window_inputs(*_moved(lane_map, messages, RigidMotion(angle_rad=angle)), cfg)
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    checked = 0
    for ga, gb in zip(reference, rotated, strict=True):
        assert ga.node_track_ids == gb.node_track_ids
        np.testing.assert_allclose(gb.adjacency, ga.adjacency, rtol=INPUT_ULPS, atol=INPUT_ULPS)
        for name in ("ped_dynamics", "ego_dynamics"):
            a, b = getattr(ga, name).astype(np.float64), getattr(gb, name)
            for cols in (slice(0, 2), slice(2, 4)):
                np.testing.assert_allclose(b[..., cols], a[..., cols] @ rot.T, rtol=1e-5, atol=1e-4)
        for section in range(5):
            xy_a = ga.nodes[..., section * 7 + 2 : section * 7 + 4].astype(np.float64)
            xy_b = gb.nodes[..., section * 7 + 2 : section * 7 + 4]
            # both unclipped (|x|, |y| < 20 m before and after): the rotated offsets, scaled
            inside = (np.abs(xy_a).max(-1) < 0.7) & (np.abs(xy_b).max(-1) < 0.7)
            np.testing.assert_allclose(xy_b[inside], xy_a[inside] @ rot.T, atol=1e-6)
            checked += int((inside & (np.abs(xy_a).max(-1) > 0.05)).sum())
    assert checked > 100
