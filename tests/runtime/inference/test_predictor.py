import math
from pathlib import Path

import numpy as np
import onnx
import pytest

from graphsim.runtime import PREPROCESS_VERSION
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.inference import predictor as predictor_module
from graphsim.runtime.inference.history import resample_window
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.inference.state import (
    DropReason,
    FrameRejectedError,
    StateConfig,
    VehicleState,
    predictions_by_track,
)
from graphsim.runtime.preprocessing.preprocessor import Preprocessor
from graphsim.runtime.proto import pb
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene

PERIOD_NS = 100_000_000


@pytest.fixture(scope="module")
def predictor(graphsim_model_path):
    return Predictor(graphsim_model_path)


@pytest.fixture(scope="module")
def lane_map():
    return grid_lane_map()


def scene(rate_hz=10.0, frames=12, noise=0.02, seed=3):
    return synthetic_scene(3, 8, frames, rate_hz=rate_hz, seed=seed, position_noise_m=noise)


def run(state, frames):
    return [state.update(f) for f in frames]


def test_predictor_matches_a_direct_session_run(predictor, lane_map):
    frames = scene(frames=5)
    from graphsim.runtime.preprocessing.tracks import frame_from_proto

    inputs = Preprocessor(lane_map, predictor.metadata.preprocess).prepare_frames([frame_from_proto(f) for f in frames])
    assert inputs.num_targets == 3
    probs = predictor.predict(inputs)
    assert probs.shape == (3,) and probs.dtype == np.float32
    assert ((probs >= 0) & (probs <= 1)).all()
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1  # as the predictor: the same kernels in the same order on any CPU
    direct = ort.InferenceSession(str(predictor.model_path), options).run(["probability"], inputs.feeds())[0]
    # Equal in principle; the tolerance only allows onnxruntime a different reduction split (≤ 1e-6 is
    # ~ 16 fp32 ulps of a probability, far above one re-ordering's rounding).
    np.testing.assert_allclose(probs, direct, rtol=1e-5, atol=1e-6)


def test_session_runs_with_the_measured_options(graphsim_model_path):
    import onnxruntime as ort

    options = Predictor(graphsim_model_path, intra_op_threads=2)._session.get_session_options()
    assert (options.intra_op_num_threads, options.inter_op_num_threads) == (2, 1)
    assert options.execution_mode == ort.ExecutionMode.ORT_SEQUENTIAL
    assert options.graph_optimization_level == ort.GraphOptimizationLevel.ORT_ENABLE_ALL  # NCHWc layouts
    # the alternatives measured within 1 %: onnxruntime's defaults stay
    assert options.enable_mem_pattern and options.enable_cpu_mem_arena


@pytest.mark.parametrize("bad", [math.inf, -math.inf, math.nan])
def test_non_finite_model_inputs_are_refused_naming_input_and_target(predictor, lane_map, bad):
    import dataclasses

    from graphsim.runtime.preprocessing.tracks import frame_from_proto

    frames = [frame_from_proto(f) for f in scene(frames=5)]
    inputs = Preprocessor(lane_map, predictor.metadata.preprocess).prepare_frames(frames)
    ego = inputs.ego_dynamics.copy()
    ego[1, 2, 0] = bad  # what float32 made of a pedestrian 1e300 m away before coordinates were bounded
    with pytest.raises(GraphsimInputError, match=f"'ego_dynamics' of target '{inputs.target_track_ids[1]}'"):
        predictor.predict(dataclasses.replace(inputs, ego_dynamics=ego))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_all_finite_equals_the_elementwise_test(dtype):
    rng = np.random.default_rng(0)
    big = np.finfo(dtype).max / 4  # finite, but its square overflows: the elementwise fallback decides
    for shape in [(0,), (1,), (7, 5), (3, 5, 4, 4)]:
        for bad in [None, math.inf, -math.inf, math.nan, big, -big]:
            arr = rng.standard_normal(shape).astype(dtype)
            if bad is not None and arr.size:
                arr.reshape(-1)[rng.integers(arr.size)] = bad
            assert predictor_module.all_finite(arr) == bool(np.isfinite(arr).all()), (shape, bad)
    strided = rng.standard_normal((4, 6)).astype(dtype)[:, ::2]
    strided[2, 1] = math.nan
    assert not predictor_module.all_finite(strided)


def test_predict_finite_is_predict_without_the_check(predictor, lane_map):
    from graphsim.runtime.preprocessing.tracks import frame_from_proto

    inputs = Preprocessor(lane_map, predictor.metadata.preprocess).prepare_frames(
        [frame_from_proto(f) for f in scene(frames=5)]
    )
    np.testing.assert_array_equal(predictor.predict_finite(inputs), predictor.predict(inputs))
    empty = predictor.predict_finite(_without_targets(inputs))
    assert empty.shape == (0,) and empty.dtype == np.float32


def _without_targets(inputs):
    import dataclasses

    return dataclasses.replace(
        inputs,
        target_track_ids=(),
        nodes=inputs.nodes[:0],
        adjacency=inputs.adjacency[:0],
        node_mask=inputs.node_mask[:0],
        ped_dynamics=inputs.ped_dynamics[:0],
        ego_dynamics=inputs.ego_dynamics[:0],
        node_columns=None if inputs.node_columns is None else inputs.node_columns[:0],
    )


def test_missing_default_model_names_the_file(monkeypatch, tmp_path):
    missing = tmp_path / "models" / "graphsim_default.onnx"
    monkeypatch.setattr(predictor_module, "default_model_path", lambda: missing)
    with pytest.raises(GraphsimInputError, match=r"graphsim_default\.onnx"):
        Predictor()
    with pytest.raises(GraphsimInputError, match=r"nope\.onnx"):
        Predictor(tmp_path / "nope.onnx")


def test_shipped_model_names_resolve(tmp_path, monkeypatch):
    assert predictor_module.resolve_model_path(None) == predictor_module.default_model_path()
    assert predictor_module.resolve_model_path("default-int8").name == "graphsim_default_int8.onnx"
    monkeypatch.chdir(tmp_path)
    (tmp_path / "default").write_bytes(b"")  # an existing file wins over the shipped name
    assert predictor_module.resolve_model_path("default") == Path("default")
    with pytest.raises(GraphsimInputError, match=r"no shipped model named 'big'.*default, default-int8"):
        predictor_module.shipped_model_path("big")
    with pytest.raises(GraphsimInputError, match=r"'big' does not exist \(shipped model names: default, default-int8"):
        Predictor("big")


def test_shipped_int8_model_agrees_with_fp32(lane_map):
    fp32, int8 = Predictor("default"), Predictor("default-int8")
    assert int8.model_id == fp32.model_id + "-int8"
    assert int8.metadata.preprocess == fp32.metadata.preprocess and int8.threshold == fp32.threshold
    from graphsim.runtime.preprocessing.tracks import frame_from_proto

    pre = Preprocessor(lane_map, fp32.metadata.preprocess)
    frames = [frame_from_proto(f) for f in synthetic_scene(20, 100, 5, seed=1)]
    inputs = pre.prepare_frames(frames)
    p32, p8 = fp32.predict(inputs), int8.predict(inputs)
    assert inputs.num_targets == 20
    # The int8 model's integers are exact on every ISA (tests/export/test_int8_saturation.py), so |Δp| is
    # quantisation error only, the same on any CPU up to fp32 rounding; 0.1 is the int8 accuracy goal
    # (these frames: 0.033; the shipped default-int8's calibration windows: max 0.090, docs/results.md).
    assert np.abs(p32 - p8).max() < 0.1 and not np.array_equal(p32, p8)


def test_not_a_model_is_refused(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not an onnx model")
    with pytest.raises(GraphsimInputError, match=r"bad\.onnx"):
        Predictor(bad)


def test_preprocess_version_mismatch_is_refused(graphsim_model_path, tmp_path):
    model = onnx.load(str(graphsim_model_path))
    for prop in model.metadata_props:
        if prop.key == "graphsim.preprocess_version":
            prop.value = str(PREPROCESS_VERSION + 1)
    path = tmp_path / "old.onnx"
    onnx.save(model, str(path))
    with pytest.raises(GraphsimInputError) as err:
        Predictor(path)
    message = str(err.value)
    assert "old.onnx" in message
    assert f"preprocess_version {PREPROCESS_VERSION + 1}" in message
    assert f"preprocess_version {PREPROCESS_VERSION}" in message


def test_fewer_than_t_frames_give_no_prediction(predictor, lane_map):
    state = VehicleState(predictor, lane_map)
    outs = run(state, scene(frames=6))
    for out in outs[:4]:
        assert len(out.pedestrians) == 0
    assert {p.track_id for p in outs[4].pedestrians} == {"ped-0", "ped-1", "ped-2"}
    assert [o.timestamp_ns for o in outs] == [f.timestamp_ns for f in scene(frames=6)]
    assert all(o.model_id == predictor.model_id for o in outs)
    for p in outs[5].pedestrians:
        assert p.crossing == (p.probability >= predictor.threshold)


def test_predictions_equal_batch_preprocessing_of_the_last_t_frames(predictor, lane_map):
    """At 10 Hz the grid is the input: the state must reproduce offline preprocessing exactly."""
    from graphsim.runtime.preprocessing.tracks import frame_from_proto

    frames = scene(frames=8)
    state = VehicleState(predictor, lane_map)
    outs = run(state, frames)
    pre = Preprocessor(lane_map, predictor.metadata.preprocess)
    inputs = pre.prepare_frames([frame_from_proto(f) for f in frames[-5:]])
    want = dict(zip(inputs.target_track_ids, predictor.predict(inputs).tolist(), strict=True))
    got = predictions_by_track(outs[-1])
    assert got.keys() == want.keys()
    for tid in want:
        # the same float32 inputs through the same session: equal up to a reduction re-ordering (see above)
        assert got[tid] == pytest.approx(want[tid], abs=1e-6)


def test_20hz_input_is_resampled_to_the_10hz_grid(predictor, lane_map):
    fast = scene(rate_hz=20.0, frames=16, noise=0.0)
    slow = scene(rate_hz=10.0, frames=8, noise=0.0)
    # Same seed, same motion: every other 20 Hz frame is a 10 Hz frame.
    assert [f.timestamp_ns for f in fast[::2]] == [f.timestamp_ns for f in slow]
    outs_fast = run(VehicleState(predictor, lane_map), fast)
    outs_slow = run(VehicleState(predictor, lane_map), slow)
    # 0.4 s of history at 20 Hz is 9 frames.
    assert [len(o.pedestrians) for o in outs_fast[:9]] == [0] * 8 + [3]
    for i, out in enumerate(outs_slow[4:], start=4):
        got, want = predictions_by_track(outs_fast[2 * i]), predictions_by_track(out)
        assert got.keys() == want.keys()
        for tid in want:
            # resampling the 20 Hz track rounds float64 positions differently before the float32 cast:
            # inputs differ by ~1 float32 ulp (1e-7 relative), which the model amplifies far less than 100×
            assert got[tid] == pytest.approx(want[tid], abs=1e-5)


def test_5hz_input_is_interpolated_to_the_10hz_grid(predictor, lane_map):
    slow = scene(rate_hz=5.0, frames=6, noise=0.0)
    ref = scene(rate_hz=10.0, frames=11, noise=0.0)
    outs_slow = run(VehicleState(predictor, lane_map), slow)
    outs_ref = run(VehicleState(predictor, lane_map), ref)
    assert [len(o.pedestrians) for o in outs_slow[:3]] == [0, 0, 3]
    for i in range(2, 6):
        got, want = predictions_by_track(outs_slow[i]), predictions_by_track(outs_ref[2 * i])
        assert got.keys() == want.keys()
        for tid in want:
            # interpolated 5 Hz positions equal the 10 Hz ones only up to float64 rounding of the
            # interpolation weights (plus the yaw of the nearer frame): a modelling bound, not an ISA one
            assert got[tid] == pytest.approx(want[tid], abs=1e-4)


def test_resample_window_interpolates_positions_and_takes_nearest_yaw():
    ts = np.array([0, 200, 400], dtype=np.int64)
    present = np.array([[True, True], [True, False], [True, True]])
    xy = np.array([[[0.0, 0.0], [10.0, 0.0]], [[2.0, 0.0], [0.0, 0.0]], [[4.0, 2.0], [14.0, 0.0]]])
    yaw = np.array([[0.0, 1.0], [0.5, 0.0], [1.0, 3.0]])
    size = np.ones((3, 2, 2))
    grid = np.array([0, 100, 200, 300, 400, 450, 500], dtype=np.int64)
    out_present, out_xy, out_yaw, _ = resample_window(ts, present, xy, yaw, size, grid, tolerance_ns=50)
    np.testing.assert_array_equal(out_present[:, 0], [True, True, True, True, True, True, False])
    np.testing.assert_allclose(out_xy[:, 0, 0], [0, 1, 2, 3, 4, 4, 0])
    np.testing.assert_allclose(out_xy[3, 0], [3.0, 1.0])
    # Track 1 skips the middle frame: interpolated across it, yaw from the nearer observation.
    np.testing.assert_allclose(out_xy[:5, 1, 0], [10, 11, 12, 13, 14])
    np.testing.assert_allclose(out_yaw[:5, 1], [1.0, 1.0, 1.0, 3.0, 3.0])
    np.testing.assert_allclose(out_yaw[:5, 0], [0.0, 0.0, 0.5, 0.5, 1.0])


def drop_pedestrian(frame, track_id):
    out = pb.TrackedObjects()
    out.CopyFrom(frame)
    del out.objects[:]
    out.objects.extend(o for o in frame.objects if o.track_id != track_id)
    return out


def test_gap_longer_than_the_window_restarts_the_track(predictor, lane_map):
    frames = scene(frames=18)
    # ped-0 vanishes for frames 6..11 (0.7 s gap between observations > 0.5 s window).
    frames = [drop_pedestrian(f, "ped-0") if 6 <= i <= 11 else f for i, f in enumerate(frames)]
    outs = run(VehicleState(predictor, lane_map), frames)
    has = ["ped-0" in predictions_by_track(o) for o in outs]
    assert has == [False] * 4 + [True, True] + [False] * 6 + [False] * 4 + [True, True]
    # The others never lost track.
    assert all("ped-1" in predictions_by_track(o) for o in outs[4:])


def test_short_gap_is_bridged_by_interpolation(predictor, lane_map):
    frames = scene(frames=10)
    frames = [drop_pedestrian(f, "ped-0") if i in (6, 7) else f for i, f in enumerate(frames)]
    outs = run(VehicleState(predictor, lane_map), frames)
    has = ["ped-0" in predictions_by_track(o) for o in outs]
    # Absent from the incoming frame: no prediction; back after a 0.3 s gap: predicted at once.
    assert has == [False] * 4 + [True, True, False, False, True, True]


def nan_frame(frame):
    out = pb.TrackedObjects()
    out.CopyFrom(frame)
    out.objects[1].x = math.nan
    return out


def test_bad_frames_are_refused_with_a_reason_and_leave_the_state_untouched(predictor, lane_map):
    frames = scene(frames=9)
    clean = run(VehicleState(predictor, lane_map, StateConfig(max_objects_per_frame=8, max_tracks=20)), frames)
    state = VehicleState(predictor, lane_map, StateConfig(max_objects_per_frame=8, max_tracks=20))
    outs = []
    big = pb.TrackedObjects()
    big.CopyFrom(frames[3])
    big.timestamp_ns += 50_000_000
    big.objects.add(track_id="extra", category=pb.VEHICLE, x=1.0, y=1.0, length=4.0, width=2.0)
    unknown = pb.TrackedObjects()
    unknown.CopyFrom(frames[4])
    unknown.objects[0].category = 0
    for i, frame in enumerate(frames):
        outs.append(state.update(frame))
        if i == 3:
            cases = [
                (nan_frame(frames[4]), DropReason.MALFORMED),
                (unknown, DropReason.MALFORMED),
                (big, DropReason.OVERSIZED),
                (frames[3], DropReason.DUPLICATE),
                (frames[2], DropReason.OUT_OF_ORDER),
            ]
            for bad, reason in cases:
                with pytest.raises(FrameRejectedError) as err:
                    state.update(bad)
                assert err.value.reason is reason
                assert isinstance(err.value, GraphsimInputError)
            with pytest.raises(FrameRejectedError) as err:
                state.update_bytes(b"\xff\xff\xff garbage")
            assert err.value.reason is DropReason.MALFORMED
    assert [o.SerializeToString(deterministic=True) for o in outs] == [
        o.SerializeToString(deterministic=True) for o in clean
    ]


def test_update_bytes_matches_update(predictor, lane_map):
    frames = scene(frames=6)
    a, b = VehicleState(predictor, lane_map), VehicleState(predictor, lane_map)
    for f in frames:
        want = a.update(f)
        got = pb.CrossingPredictions.FromString(b.update_bytes(f.SerializeToString()))
        assert got == want
    assert b.last_timing.total_ms > 0 and b.last_timing.inference_ms > 0


def test_a_large_backward_jump_restarts_the_source(predictor, lane_map):
    frames = scene(frames=6)
    state = VehicleState(predictor, lane_map)
    run(state, frames)
    assert state.restarts == 0
    later = scene(frames=6)
    for f in later:
        f.timestamp_ns += 10_000_000_000
    run(state, later)
    outs = run(state, frames)  # the source restarted from its beginning
    assert state.restarts == 1
    assert [len(o.pedestrians) for o in outs] == [0, 0, 0, 0, 3, 3]


def test_no_map_means_no_predictions_until_set(predictor, lane_map):
    state = VehicleState(predictor)
    frames = scene(frames=7)
    outs = run(state, frames[:5])
    assert not state.has_map and all(len(o.pedestrians) == 0 for o in outs)
    state.set_map(lane_map)
    assert len(state.update(frames[5]).pedestrians) == 3
    # An empty payload decodes to an empty LaneMap: refused, and the map in use stays.
    with pytest.raises(GraphsimInputError, match="no lanes"):
        state.set_map(pb.LaneMap())
    assert len(state.update(frames[6]).pedestrians) == 3


def test_idle_tracks_are_evicted_and_tracks_are_capped(predictor, lane_map):
    frames = scene(frames=30)
    state = VehicleState(predictor, lane_map, StateConfig(idle_timeout_s=1.0))
    run(state, frames[:5])
    assert state.num_tracks == 9
    run(state, [drop_pedestrian(f, "ped-0") for f in frames[5:30]])
    assert state.num_tracks == 8  # ped-0 unseen for 2.5 s > 1 s
    capped = VehicleState(predictor, lane_map, StateConfig(max_objects_per_frame=8, max_tracks=9))
    extra = pb.TrackedObjects()
    extra.CopyFrom(frames[1])
    del extra.objects[0]
    extra.objects.add(track_id="newcomer", category=pb.VEHICLE, x=3.0, y=3.0, length=4.0, width=2.0)
    capped.update(frames[0])
    capped.update(extra)
    assert capped.num_tracks == 9  # ped-0 (least recently seen) made room for the newcomer


def test_state_config_is_validated():
    with pytest.raises(GraphsimInputError, match="max_tracks"):
        StateConfig(max_objects_per_frame=100, max_tracks=50)
    with pytest.raises(GraphsimInputError, match="idle_timeout_s"):
        StateConfig(idle_timeout_s=0)


def test_a_new_ego_id_restarts_the_history(predictor, lane_map):
    """A new ego track id is a new perception session: old tracks must not feed new windows."""
    frames = scene(frames=10)
    for f in frames[6:]:
        f.ego.track_id = "ego-after-reboot"
    state = VehicleState(predictor, lane_map)
    outs = run(state, frames)
    assert state.restarts == 1
    assert [len(o.pedestrians) for o in outs] == [0, 0, 0, 0, 3, 3, 0, 0, 0, 0]
