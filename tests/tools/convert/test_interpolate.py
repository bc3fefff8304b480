import math

import numpy as np
import pytest

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.tools.convert import quaternions
from graphsim.tools.convert.interpolate import lerp_at, slerp_at, track_frames, upsample_timestamps
from graphsim.tools.convert.nuscenes import NuScenesConfig, index_scenes, scene_tracks
from graphsim.tools.convert.nuscenes_tables import load_tables

from . import nuscenes_fixture as fx


@pytest.fixture(scope="module")
def release(tmp_path_factory):
    root = tmp_path_factory.mktemp("nusc")
    info = fx.write_release(root)
    tables = load_tables(info["root"])
    return tables, index_scenes(tables), info


def _scene(tables):
    return next(iter(tables.tables["scene"].values()))


def _track(tracks, token):
    obj = tracks.objects
    k = obj.track_ids.index(token)
    rows = obj.track_index == k
    return obj.frame_index[rows], obj.xyz_m[rows], obj.yaw_rad[rows], obj.size_m[rows]


def test_upsample_timestamps_keeps_keyframes_every_fifth_frame():
    keys = np.array([0, 500, 999, 1500], dtype=np.int64)
    frames = upsample_timestamps(keys, 5)
    assert frames.size == 16
    np.testing.assert_array_equal(frames[::5], keys)
    np.testing.assert_array_equal(frames[:5], [0, 100, 200, 300, 400])
    with pytest.raises(GraphsimInputError):
        upsample_timestamps(np.array([0, 500, 500]), 5)


def test_slerp_halfway_between_two_yaws():
    for a, b, mid in ((0.2, 1.0, 0.6), (-1.0, 2.0, 0.5), (3.0, -3.0, math.pi)):
        q = quaternions.slerp(quaternions.from_yaw(a), quaternions.from_yaw(b), 0.5)
        err = (quaternions.yaw_rad(q) - mid + math.pi) % (2 * math.pi) - math.pi
        assert abs(err) < 1e-12, (a, b)
    # slerp in time: a quarter of the way from 0 to 1 rad at t = 25 of 100
    q = slerp_at(np.array([0, 100]), quaternions.from_yaw(np.array([0.0, 1.0])), np.array([25]))
    assert quaternions.yaw_rad(q)[0] == pytest.approx(0.25, abs=1e-12)


def test_lerp_is_exact_for_constant_velocity():
    key = np.array([0, 1000, 2500], dtype=np.int64)
    values = np.column_stack([2.0 * key, -1.0 * key]).astype(float)
    q = np.array([0, 10, 999, 1700, 2500], dtype=np.int64)
    np.testing.assert_allclose(lerp_at(key, values, q), np.column_stack([2.0 * q, -1.0 * q]), atol=1e-9)


def test_box_on_a_circle_keeps_its_radius_and_tangent_heading(release):
    tables, index, _ = release
    tracks = scene_tracks(tables, _scene(tables), index, NuScenesConfig())
    frames, xyz, yaw, size = _track(tracks, fx._tok("ped-circle"))
    assert frames.tolist() == list(range(21))  # 5 keyframes -> 21 frames at 10 Hz
    radius = np.hypot(xyz[:, 0] - fx.CIRCLE_C[0], xyz[:, 1] - fx.CIRCLE_C[1])
    assert np.abs(radius - fx.CIRCLE_R).max() < 0.01
    assert np.abs(radius - fx.CIRCLE_R).max() > 1e-4  # chords, so not trivially exact
    t_s = fx.frame_times_s()
    expected_yaw = fx.CIRCLE_W * t_s + math.pi / 2  # constant turn rate: slerp in time is exact
    err = (yaw - expected_yaw + math.pi) % (2 * math.pi) - math.pi
    assert np.abs(err).max() < 1e-9
    # nuScenes size is [width, length, height]; graphsim's is [length, width, height]
    np.testing.assert_allclose(size, np.tile([0.7, 0.6, 1.8], (21, 1)))


def test_prev_next_chain_with_a_gap(release):
    tables, index, _ = release
    scene = _scene(tables)
    frames, _xyz, _, _ = _track(scene_tracks(tables, scene, index, NuScenesConfig()), fx._tok("car-gap"))
    # annotated at keyframes 0, 1, 3, 4: nothing is invented between keyframes 1 and 3
    assert frames.tolist() == [*range(0, 6), *range(15, 21)]
    frames2, xyz2, _, _ = _track(
        scene_tracks(tables, scene, index, NuScenesConfig(max_gap_samples=2)), fx._tok("car-gap")
    )
    assert frames2.tolist() == list(range(21))
    # bridged linearly in time: the car's analytic x = -10 + 8 t
    np.testing.assert_allclose(xyz2[:, 0], -10.0 + 8.0 * fx.frame_times_s(), atol=1e-9)
    assert track_frames(np.array([0, 1, 3]), 5, 1).tolist() == [0, 1, 2, 3, 4, 5, 15]


def test_ego_pose_interpolated_at_frame_times(release):
    tables, index, _ = release
    tracks = scene_tracks(tables, _scene(tables), index, NuScenesConfig())
    t_s = fx.frame_times_s()
    # rear-axle pose: x = v t (linear: exact), yaw = w t (constant rate: slerp exact); the box
    # centre is 1.38 m ahead of it along the heading
    yaw = fx.EGO_YAW_RATE * t_s
    np.testing.assert_allclose(tracks.ego.yaw_rad, yaw, atol=1e-9)
    np.testing.assert_allclose(tracks.ego.xyz_m[:, 0], fx.EGO_SPEED * t_s + 1.38 * np.cos(yaw), atol=1e-6)
    np.testing.assert_allclose(tracks.ego.xyz_m[:, 1], 1.38 * np.sin(yaw), atol=1e-6)
    np.testing.assert_array_equal(tracks.ego.timestamps_ns[::5], np.array(fx.key_times_us()) * 1000)
