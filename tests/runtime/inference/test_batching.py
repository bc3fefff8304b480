"""One onnxruntime run for several frames' targets gives each frame's own probabilities."""

import numpy as np
import pytest

from graphsim.runtime.inference.batching import concat_inputs, predict_together
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.preprocessing.preprocessor import Preprocessor
from graphsim.runtime.preprocessing.tracks import frame_from_proto
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene


@pytest.fixture(scope="module")
def predictor(graphsim_model_path):
    return Predictor(graphsim_model_path)


def frame_inputs(predictor, pedestrians, objects, seed):
    pre = Preprocessor(grid_lane_map(), predictor.metadata.preprocess)
    frames = [frame_from_proto(m) for m in synthetic_scene(pedestrians, objects, 5, seed=seed)]
    return pre.prepare_frames(frames)


def test_batched_probabilities_equal_each_frames_own_run(predictor):
    inputs = [frame_inputs(predictor, p, o, seed) for seed, (p, o) in enumerate([(2, 6), (5, 40), (1, 3)])]
    parts = [inputs[0], None, inputs[1], inputs[2]]
    sizes = {p.nodes.shape[2] for p in parts if p is not None}
    assert len(sizes) >= 2  # different node counts: the smaller ones are padded
    together = predict_together(predictor, parts)
    alone = [np.zeros(0, np.float32) if p is None else predictor.predict(p) for p in parts]
    assert [len(a) for a in together] == [2, 0, 5, 1]
    for a, b in zip(together, alone, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-5)  # float rounding of other GEMM shapes only


def test_concat_pads_with_the_preprocessings_padding(predictor):
    small, big = frame_inputs(predictor, 1, 2, 0), frame_inputs(predictor, 3, 30, 1)
    both = concat_inputs([small, big])
    n_small, n = small.nodes.shape[2], both.nodes.shape[2]
    assert both.target_track_ids == small.target_track_ids + big.target_track_ids
    assert (both.nodes[0, :, n_small:] == 0).all() and (both.node_mask[0, n_small:] == 0).all()
    pad = both.adjacency[0, :, n_small:, n_small:]
    assert (pad == np.eye(n - n_small, dtype=np.float32)).all()
    assert (both.adjacency[0, :, :n_small, n_small:] == 0).all()
