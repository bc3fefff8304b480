import json
import shutil

import numpy as np
import pytest

import graphsim.train.data.windows as data_mod
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.mcap_log import LogWriter
from graphsim.runtime.preprocessing.config import Clustering, FeatureScales, PreprocessConfig
from graphsim.runtime.preprocessing.inputs import GraphInputs
from graphsim.runtime.preprocessing.preprocessor import Preprocessor
from graphsim.runtime.preprocessing.tracks import window_from_frames
from graphsim.train.data.config import DataConfig, Split
from graphsim.train.data.logs import load_log, split_pedestrians
from graphsim.train.data.windows import cache_path, collate, prepare_dataset
from tests.runtime.helpers import frame, straight_lane_map


def _keys(ws):
    return {ws.pedestrian_keys[i] for i in ws.pedestrian}


def test_split_pedestrians_keeps_ratio_and_is_a_partition():
    peds = [(f"p{i}", i % 4 == 0) for i in range(200)]  # 25 % crossing
    split = split_pedestrians(peds, 0.7, seed=1)
    assert set(split) == {k for k, _ in peds}
    for part in (Split.TRAIN, Split.TEST):
        members = [c for k, c in peds if split[k] is part]
        assert np.mean(members) == pytest.approx(0.25, abs=0.01)
    assert sum(split[k] is Split.TRAIN for k, _ in peds) == 140
    assert split_pedestrians(peds, 0.7, seed=1) == split
    assert split_pedestrians(peds, 0.7, seed=2) != split


def test_prepared_splits_are_disjoint_by_pedestrian_and_stratified(synth_data):
    data = prepare_dataset(synth_data, PreprocessConfig(), progress=False)
    train, test = data.get(Split.TRAIN), data.get(Split.TEST)
    assert _keys(train).isdisjoint(_keys(test))
    assert len(_keys(train)) + len(_keys(test)) == data.stats["pedestrians"] == 18
    # 6 crossing, 12 other pedestrians -> 4 + 8 train, 2 + 4 test; 6 windows each (tte 20, 18, ..., 10)
    assert (len(train), train.num_positive, len(test), test.num_positive) == (72, 24, 36, 12)
    with pytest.raises(GraphsimInputError, match="no 'val' windows"):
        data.get(Split.VAL)


def test_manifest_split_is_used(synth_data, tmp_path):
    d = tmp_path / "data"
    shutil.copytree(synth_data, d)
    manifest = {"splits": {"train": ["log00.mcap"], "val": ["log01.mcap"], "test": ["log02.mcap"]}}
    (d / "manifest.json").write_text(json.dumps(manifest))
    data = prepare_dataset(d, PreprocessConfig(), progress=False)
    for split, log in ((Split.TRAIN, "log00"), (Split.VAL, "log01"), (Split.TEST, "log02")):
        assert {k.split("::")[0] for k in _keys(data.get(split))} == {f"{log}.mcap"}
    (d / "manifest.json").write_text(json.dumps({"splits": {"train": ["log00.mcap"]}}))
    with pytest.raises(GraphsimInputError, match="not listed in the manifest"):
        prepare_dataset(d, PreprocessConfig(), progress=False)
    (d / "manifest.json").write_text(json.dumps({"splits": {"holdout": ["log00.mcap"]}}))
    with pytest.raises(GraphsimInputError, match="unknown split 'holdout'"):
        prepare_dataset(d, PreprocessConfig(), progress=False)


def test_scales_are_fitted_on_training_windows_with_the_runtime_preprocessor(synth_data):
    data = prepare_dataset(synth_data, PreprocessConfig(), progress=False)
    # the ego (4.5 m x 1.9 m, 8 m/s) is the largest and fastest node of every window
    assert data.preprocess.scales.speed_mps == pytest.approx(8.0, rel=1e-5)
    assert data.preprocess.scales.length_m == pytest.approx(4.5, rel=1e-6)
    assert data.preprocess.scales.width_m == pytest.approx(1.9, rel=1e-6)
    # the stored window equals a direct prepare() with the fitted config
    log = load_log(synth_data / "log00.mcap", synth_data)
    train = data.get(Split.TRAIN)
    i = next(j for j in range(len(train)) if train.pedestrian_keys[train.pedestrian[j]].startswith("log00.mcap"))
    key = train.pedestrian_keys[train.pedestrian[i]]
    end = int(np.searchsorted(log.timestamps_ns, train.end_timestamp_ns[i]))
    window = window_from_frames(log.frames[end - 4 : end + 1])
    direct = Preprocessor(log.lane_map, data.preprocess).prepare(window, targets=[key.split("::")[1]])
    stored = train.window(i)
    for name in ("nodes", "adjacency", "node_mask", "ped_dynamics", "ego_dynamics"):
        np.testing.assert_array_equal(getattr(stored, name), getattr(direct, name))


def test_no_scale_fitting_keeps_config_scales(synth_data):
    pre = PreprocessConfig(scales=FeatureScales(10.0, 5.0, 2.0))
    data = prepare_dataset(synth_data, pre, DataConfig(fit_scales=False), progress=False)
    assert data.preprocess == pre


def test_cache_hit_and_miss(synth_data, tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    first = prepare_dataset(synth_data, PreprocessConfig(), cache_dir=cache, progress=False)
    entry = cache_path(cache, first.cache_key)
    assert entry.is_file() and entry.suffix == ".npz"
    with np.load(entry, allow_pickle=False) as z:  # plain arrays, no pickled objects
        assert "train/nodes" in z.files

    def no_reading(*_args, **_kwargs):
        raise AssertionError("cache hit must not read the logs")

    monkeypatch.setattr(data_mod, "load_log", no_reading)
    hit = prepare_dataset(synth_data, PreprocessConfig(), cache_dir=cache, progress=False)
    assert hit.preprocess == first.preprocess and hit.stats == first.stats
    for split in first.splits:
        np.testing.assert_array_equal(hit.get(split).nodes, first.get(split).nodes)
        assert hit.get(split).pedestrian_keys == first.get(split).pedestrian_keys
    with pytest.raises(AssertionError, match="must not read"):  # another preprocessing config misses
        prepare_dataset(synth_data, PreprocessConfig(clustering=Clustering.NONE), cache_dir=cache, progress=False)
    with pytest.raises(AssertionError, match="must not read"):  # another split seed misses
        prepare_dataset(synth_data, PreprocessConfig(), DataConfig(split_seed=5), cache_dir=cache, progress=False)


def test_two_preparations_of_one_entry_at_once_both_finish_and_leave_one_whole_entry(synth_data, tmp_path, monkeypatch):
    # the second process saves the same entry between the first's write and its rename
    cache = tmp_path / "cache"
    real_savez = np.savez
    nested = []

    def savez_then_another_process(file, **arrays):
        real_savez(file, **arrays)
        if not nested:
            nested.append(None)
            nested[0] = prepare_dataset(synth_data, PreprocessConfig(), cache_dir=cache, progress=False)

    monkeypatch.setattr(np, "savez", savez_then_another_process)
    first = prepare_dataset(synth_data, PreprocessConfig(), cache_dir=cache, progress=False)
    monkeypatch.setattr(np, "savez", real_savez)
    assert nested and nested[0].cache_key == first.cache_key
    assert [p.name for p in cache.iterdir()] == [cache_path(cache, first.cache_key).name]  # no temporary left
    hit = prepare_dataset(synth_data, PreprocessConfig(), cache_dir=cache, progress=False)
    for split in first.splits:
        np.testing.assert_array_equal(hit.get(split).nodes, first.get(split).nodes)


def test_a_failed_cache_write_leaves_neither_an_entry_nor_a_temporary(synth_data, tmp_path, monkeypatch):
    cache = tmp_path / "cache"

    def disk_full(file, **arrays):
        if hasattr(file, "write"):  # a partly written temporary
            file.write(b"PK")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez", disk_full)
    with pytest.raises(OSError, match="No space left"):
        prepare_dataset(synth_data, PreprocessConfig(), cache_dir=cache, progress=False)
    assert list(cache.iterdir()) == []


def test_cache_misses_when_a_log_changes(synth_data, tmp_path):
    d = tmp_path / "data"
    shutil.copytree(synth_data, d)
    cache = tmp_path / "cache"
    a = prepare_dataset(d, PreprocessConfig(), cache_dir=cache, progress=False)
    with open(d / "log02.mcap", "ab") as f:
        f.write(b"\0")  # trailing garbage after the mcap footer is still one changed byte of content
    assert data_mod.data_hash(d, data_mod.discover_logs(d), DataConfig()) != a.data_hash


def _inputs(n, value, mask=None):
    return GraphInputs(
        target_track_ids=("t",),
        nodes=np.full((1, 5, n, 35), value, np.float32),
        adjacency=np.full((1, 5, n, n), value, np.float32),
        node_mask=np.ones((1, n), np.float32) if mask is None else mask,
        ped_dynamics=np.full((1, 5, 4), value, np.float32),
        ego_dynamics=np.full((1, 5, 4), value, np.float32),
    )


def test_collate_pads_with_isolated_masked_nodes():
    b = collate([_inputs(2, 3.0), _inputs(4, 7.0)])
    assert b.nodes.shape == (2, 5, 4, 35) and b.adjacency.shape == (2, 5, 4, 4)
    np.testing.assert_array_equal(b.node_mask, [[1, 1, 0, 0], [1, 1, 1, 1]])
    assert (b.nodes[0, :, :2] == 3).all() and (b.nodes[0, :, 2:] == 0).all()
    assert (b.adjacency[0, :, :2, :2] == 3).all()
    np.testing.assert_array_equal(b.adjacency[0, 0, 2:, :], [[0, 0, 1, 0], [0, 0, 0, 1]])
    assert (b.adjacency[0, :, :2, 2:] == 0).all()
    assert (b.adjacency[1] == 7).all()
    with pytest.raises(GraphsimInputError):
        collate([])


def test_logs_without_labels_or_map_are_refused_naming_the_file(tmp_path):
    d = tmp_path / "data"
    with LogWriter(d / "nolabels.mcap") as w:
        w.write_map(straight_lane_map(), 0)
        w.write_tracks(frame(1, (0.0, 0.0), []))
    with pytest.raises(GraphsimInputError, match=r"nolabels\.mcap.*CrossingLabels"):
        prepare_dataset(d, PreprocessConfig(), progress=False)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(GraphsimInputError, match=r"no \.mcap logs"):
        prepare_dataset(empty, PreprocessConfig(), progress=False)


def test_preparing_one_split_gives_the_same_windows(synth_data):
    full = prepare_dataset(synth_data, PreprocessConfig(), progress=False)
    only = prepare_dataset(synth_data, PreprocessConfig(), progress=False, splits=[Split.TEST])
    assert set(only.splits) == {Split.TEST} and only.preprocess == full.preprocess
    assert only.cache_key != full.cache_key
    np.testing.assert_array_equal(only.get(Split.TEST).adjacency, full.get(Split.TEST).adjacency)
    assert only.get(Split.TEST).pedestrian_keys == full.get(Split.TEST).pedestrian_keys


def test_p99_scales_are_the_percentile_of_the_nonzero_training_values(synth_data):
    from graphsim.train.data.config import ScaleStatistic

    unit = PreprocessConfig(scales=FeatureScales(1.0, 1.0, 1.0))
    raw = prepare_dataset(synth_data, unit, DataConfig(fit_scales=False), progress=False).get(Split.TRAIN)
    sections = raw.nodes.reshape(*raw.nodes.shape[:-1], 5, 7)
    speed = sections[..., 4].ravel()
    fitted = prepare_dataset(
        synth_data, PreprocessConfig(), DataConfig(scale_statistic=ScaleStatistic.P99), progress=False
    )
    assert fitted.preprocess.scales.speed_mps == pytest.approx(np.quantile(speed[speed > 0], 0.99), rel=1e-5)
    assert fitted.preprocess.scales.speed_mps <= speed.max()


def test_a_rotated_world_keeps_the_windows_and_turns_the_map_axes_inputs(synth_data):
    from graphsim.runtime.preprocessing.config import DynamicsFrame, FeatureFrame

    for feature_frame, same in ((FeatureFrame.EGO_HEADING, True), (FeatureFrame.MAP, False)):
        pre = PreprocessConfig(dynamics_frame=DynamicsFrame.TARGET_RELATIVE, feature_frame=feature_frame)
        a = prepare_dataset(synth_data, pre, DataConfig(fit_scales=False), progress=False).get(Split.TEST)
        b = prepare_dataset(synth_data, pre, DataConfig(fit_scales=False, world_rotation_deg=70.0), progress=False).get(
            Split.TEST
        )
        assert len(a) == len(b) and (a.labels == b.labels).all()
        close = np.allclose(a.ped_dynamics, b.ped_dynamics, atol=1e-5)
        assert close == same
