"""The per-log preparation job prepares the targets of one window together and gives, array for
array and bit for bit, what a one-target ``Preprocessor.prepare`` call gives each window."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("libsumo")

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import DynamicsFrame, FeatureFrame, FeatureScales, PreprocessConfig
from graphsim.runtime.preprocessing.inputs import INPUT_NAMES
from graphsim.runtime.preprocessing.preprocessor import Preprocessor
from graphsim.tools.sim.config import NetworkConfig, SimConfig
from graphsim.tools.sim.dataset import generate_benchmark
from graphsim.train.data.config import DataConfig
from graphsim.train.data.logs import discover_logs, load_log
from graphsim.train.data.sampling import LogWindows, log_jobs, prepare_log, sample_windows_of_logs
from graphsim.train.models.baselines import baseline_preprocess

EGO = PreprocessConfig(dynamics_frame=DynamicsFrame.TARGET_RELATIVE, feature_frame=FeatureFrame.EGO_HEADING)
CONFIGS = {
    "paper": PreprocessConfig(),
    "ego_heading": EGO,
    "unit_scales": dataclasses.replace(EGO, scales=FeatureScales(1.0, 1.0, 1.0)),  # the scale fit's pass
    "social_stgcnn": baseline_preprocess(EGO),  # location nodes, Laplacian-normalised star graph
}


@pytest.fixture(scope="module")
def sim_logs(tmp_path_factory):
    """One short simulated grid scene: dozens of pedestrians, windows shared by up to a few targets."""
    network = dataclasses.replace(NetworkConfig(), grid_columns=(3, 3), grid_rows=(3, 3), families=("grid",))
    config = SimConfig(scenes=1, seed=2, duration_s=20.0, warmup_s=12.0, egos_per_scene=1, ego_min_route_m=120.0,
                       ego_min_frames=20, network=network)  # fmt: skip
    out = tmp_path_factory.mktemp("sim") / "data"
    generate_benchmark(config, out, show_progress=False)
    return [load_log(p, out) for p in discover_logs(out)]


def _jobs(logs, config: PreprocessConfig) -> list[LogWindows]:
    pending, _ = sample_windows_of_logs(logs, None, DataConfig(use_manifest=False), config)
    return log_jobs(logs, pending, list(range(len(pending.windows))), config)[1]


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_a_log_job_equals_one_prepare_call_per_window(sim_logs, name):
    config = CONFIGS[name]
    jobs = _jobs(sim_logs, config)
    for job in jobs:
        pre = Preprocessor(job.lane_map, config)
        one_by_one = [pre.prepare(w, targets=[t]) for w, t in zip(job.windows, job.track_ids, strict=True)]
        together = prepare_log(job)
        assert len(together) == len(one_by_one)
        for got, want in zip(together, one_by_one, strict=True):
            assert got.target_track_ids == want.target_track_ids
            for field in INPUT_NAMES:
                a, b = getattr(got, field), getattr(want, field)
                assert a.shape == b.shape and a.dtype == b.dtype, field
                assert a.tobytes() == b.tobytes(), field  # bit for bit, not within a tolerance
    # the data exercises the batching: windows shared by targets of different node counts
    counts: dict[tuple[int, int], set[int]] = {}
    for li, job in enumerate(jobs):
        for end, got in zip(job.end_indices, prepare_log(job), strict=True):
            counts.setdefault((li, end), set()).add(got.nodes.shape[2])
    assert any(len(c) > 1 for c in counts.values())


def test_a_job_with_mismatched_lengths_is_refused(sim_logs):
    job = _jobs(sim_logs, EGO)[0]
    with pytest.raises(GraphsimInputError, match="end indices"):
        dataclasses.replace(job, end_indices=job.end_indices[:-1])


def test_target_cuts_a_batch_to_one_targets_node_count(sim_logs):
    job = _jobs(sim_logs, EGO)[0]
    pre = Preprocessor(job.lane_map, EGO)
    window = job.windows[0]
    batch = pre.prepare(window)  # every pedestrian of the window
    assert batch.num_targets > 1
    widths = set()
    for j, tid in enumerate(batch.target_track_ids):
        cut = batch.target(j)
        n = int(batch.node_mask[j].sum())
        widths.add(n)
        assert cut.target_track_ids == (tid,) and cut.nodes.shape[2] == n and cut.adjacency.shape[2:] == (n, n)
        assert (cut.node_mask == 1).all()
        np.testing.assert_array_equal(cut.node_columns, batch.node_columns[j : j + 1, :n])
        assert cut.node_track_ids == batch.node_track_ids[j : j + 1]
    assert len(widths) > 1  # some targets were padded in the batch
