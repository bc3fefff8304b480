import numpy as np

from graphsim.runtime.preprocessing.config import DynamicsFrame, PreprocessConfig
from graphsim.runtime.preprocessing.preprocessor import Preprocessor
from graphsim.runtime.preprocessing.rigid import RigidMotion, move_lane_map, move_tracks
from graphsim.runtime.preprocessing.tracks import frame_from_proto
from graphsim.train.fit.augment import rotate_windows
from tests.export import scene


def test_rotation_augmentation_equals_preprocessing_the_rotated_world_where_offsets_are_unclipped():
    cfg = PreprocessConfig(dynamics_frame=DynamicsFrame.TARGET_RELATIVE)
    messages, lane_map = scene.frames(num_frames=5, seed=2), scene.lane_map()
    angle = 2.3
    motion = RigidMotion(angle_rad=angle, tx_m=50.0, ty_m=-20.0)
    original = Preprocessor(lane_map, cfg).prepare_frames([frame_from_proto(m) for m in messages])
    moved = Preprocessor(move_lane_map(lane_map, motion), cfg).prepare_frames(
        [frame_from_proto(move_tracks(m, motion)) for m in messages]
    )
    augmented = rotate_windows(original, np.full(original.num_targets, angle))
    assert augmented.node_track_ids == moved.node_track_ids and original.num_targets > 5
    for name in ("ped_dynamics", "ego_dynamics"):
        np.testing.assert_allclose(getattr(augmented, name), getattr(moved, name), atol=2e-4)
    inside = np.abs(original.nodes).max(-1, keepdims=True) < 0.65  # |offsets| < 13 m: unclipped either way
    np.testing.assert_allclose(np.where(inside, augmented.nodes, 0), np.where(inside, moved.nodes, 0), atol=1e-6)
    assert not np.allclose(augmented.ped_dynamics, original.ped_dynamics, atol=1e-2)
    np.testing.assert_array_equal(augmented.adjacency, original.adjacency)
    assert np.abs(augmented.nodes).max() <= 1.0  # re-clipped to the signed range
