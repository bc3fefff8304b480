import dataclasses

import numpy as np
import pytest

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import DynamicsFrame, FeatureFrame, PreprocessConfig, TargetMapContext
from graphsim.runtime.preprocessing.preprocessor import Preprocessor
from graphsim.runtime.preprocessing.rigid import RigidMotion, move_lane_map, move_tracks
from graphsim.runtime.preprocessing.tracks import frame_from_proto
from graphsim.train.fit.augment import mirror_windows, rotate_windows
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


def _prepared(cfg: PreprocessConfig, motion: RigidMotion | None = None):
    messages, lane_map = scene.frames(num_frames=5, seed=2), scene.lane_map()
    if motion is not None:
        messages, lane_map = [move_tracks(m, motion) for m in messages], move_lane_map(lane_map, motion)
    return Preprocessor(lane_map, cfg).prepare_frames([frame_from_proto(m) for m in messages])


@pytest.mark.parametrize(
    ("frame", "motion", "context"),
    [
        (
            FeatureFrame.MAP,
            RigidMotion(angle_rad=0.0, tx_m=30.0, ty_m=5.0, mirror=True),
            TargetMapContext.KERB_CROSSWALK,
        ),
        (
            FeatureFrame.EGO_HEADING,
            RigidMotion(angle_rad=1.1, tx_m=-40.0, ty_m=12.0, mirror=True),
            TargetMapContext.KERB_CROSSWALK,
        ),
        (
            FeatureFrame.EGO_HEADING,
            RigidMotion(angle_rad=2.3, tx_m=15.0, ty_m=-8.0, mirror=True),
            TargetMapContext.KERB_CROSSWALK_EGO_PATH,
        ),
    ],
)
def test_mirror_augmentation_equals_preprocessing_the_mirrored_world(frame, motion, context):
    cfg = PreprocessConfig(
        dynamics_frame=DynamicsFrame.TARGET_RELATIVE, feature_frame=frame, target_map_context=context
    )
    original, mirrored = _prepared(cfg), _prepared(cfg, motion)
    flip = np.arange(original.num_targets) % 2 == 0
    augmented = mirror_windows(original, flip)
    assert augmented.node_track_ids == mirrored.node_track_ids and original.num_targets > 5
    for name in ("nodes", "ped_dynamics", "ego_dynamics"):
        got, want, kept = getattr(augmented, name), getattr(mirrored, name), getattr(original, name)
        np.testing.assert_allclose(got[flip], want[flip], atol=2e-4)
        np.testing.assert_array_equal(got[~flip], kept[~flip])
        assert not np.allclose(got[flip], kept[flip], atol=1e-2)  # the lateral inputs did change sign
    np.testing.assert_array_equal(augmented.adjacency, original.adjacency)


def test_mirror_augmentation_rejects_an_unknown_node_layout():
    inputs = _prepared(PreprocessConfig(dynamics_frame=DynamicsFrame.TARGET_RELATIVE))
    odd = dataclasses.replace(inputs, nodes=inputs.nodes[..., :30])
    with pytest.raises(GraphsimInputError, match=r"mirror augmentation supports .* got 30 features"):
        mirror_windows(odd, np.ones(inputs.num_targets, dtype=bool))
