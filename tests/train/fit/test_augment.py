import dataclasses

import numpy as np
import pytest

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import (
    DrivingSide,
    DynamicsFrame,
    FeatureFrame,
    PreprocessConfig,
    RelativeXY,
    TargetMapContext,
)
from graphsim.runtime.preprocessing.preprocessor import Preprocessor
from graphsim.runtime.preprocessing.rigid import RigidMotion, move_lane_map, move_tracks
from graphsim.runtime.preprocessing.tracks import frame_from_proto
from graphsim.train.fit.augment import Augmentation, augmenter, mirror_windows, rotate_windows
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
    augmented = rotate_windows(original, np.full(original.num_targets, angle), cfg)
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
    augmented = mirror_windows(original, flip, cfg)
    assert augmented.node_track_ids == mirrored.node_track_ids and original.num_targets > 5
    for name in ("nodes", "ped_dynamics", "ego_dynamics"):
        got, want, kept = getattr(augmented, name), getattr(mirrored, name), getattr(original, name)
        np.testing.assert_allclose(got[flip], want[flip], atol=2e-4)
        np.testing.assert_array_equal(got[~flip], kept[~flip])
        assert not np.allclose(got[flip], kept[flip], atol=1e-2)  # the lateral inputs did change sign
    np.testing.assert_array_equal(augmented.adjacency, original.adjacency)


@pytest.mark.parametrize("context", [TargetMapContext.NONE, TargetMapContext.KERB_CROSSWALK_EGO_PATH])
def test_a_mirrored_right_hand_window_is_the_mirrored_world_prepared_as_left_hand_traffic(context):
    right = PreprocessConfig(
        dynamics_frame=DynamicsFrame.TARGET_RELATIVE,
        feature_frame=FeatureFrame.EGO_HEADING,
        target_map_context=context,
        driving_side=DrivingSide.RIGHT,
    )
    left = dataclasses.replace(right, driving_side=DrivingSide.LEFT)
    motion = RigidMotion(angle_rad=0.7, tx_m=-25.0, ty_m=9.0, mirror=True)
    original, mirrored = _prepared(right), _prepared(left, motion)
    assert original.nodes.shape[-1] == right.num_node_features == left.num_node_features
    np.testing.assert_array_equal(original.nodes[:, :, 0, -1], 0.0)  # right-hand traffic: 0 on the target
    np.testing.assert_array_equal(mirrored.nodes[:, :, 0, -1], 1.0)  # left-hand traffic: 1
    np.testing.assert_array_equal(original.nodes[:, :, 1:, -1], 0.0)  # never on another node
    flip = np.arange(original.num_targets) % 2 == 1
    augmented = mirror_windows(original, flip, right)
    np.testing.assert_allclose(augmented.nodes[flip], mirrored.nodes[flip], atol=2e-4)
    np.testing.assert_array_equal(augmented.nodes[~flip], original.nodes[~flip])
    # without the column the same config keeps the layout it had, column for column
    plain = _prepared(dataclasses.replace(right, driving_side=DrivingSide.NONE))
    np.testing.assert_array_equal(plain.nodes, original.nodes[..., :-1])


def test_augmentation_refuses_windows_of_another_width_than_their_preprocessing():
    cfg = PreprocessConfig(dynamics_frame=DynamicsFrame.TARGET_RELATIVE)
    inputs = _prepared(cfg)
    odd = dataclasses.replace(inputs, nodes=inputs.nodes[..., :30])
    with pytest.raises(GraphsimInputError, match=r"mirror augmentation: the windows have 30 node features, .* 35"):
        mirror_windows(odd, np.ones(inputs.num_targets, dtype=bool), cfg)
    # a right-hand config's windows read as another layout's: refused, not mirrored in the wrong columns
    side = dataclasses.replace(cfg, driving_side=DrivingSide.RIGHT)
    with pytest.raises(GraphsimInputError, match=r"rotation augmentation: the windows have 35 .* gives 36"):
        rotate_windows(inputs, np.zeros(inputs.num_targets), side)


def test_the_augmenter_draws_per_window_and_applies_the_named_augmentation():
    cfg = PreprocessConfig(dynamics_frame=DynamicsFrame.TARGET_RELATIVE, feature_frame=FeatureFrame.EGO_HEADING)
    inputs = _prepared(cfg)
    assert augmenter(Augmentation.NONE, cfg) is None
    mirrored = augmenter(Augmentation.MIRROR, cfg)(inputs, np.random.default_rng(3))
    flip = np.random.default_rng(3).random(inputs.num_targets) < 0.5
    assert 0 < flip.sum() < inputs.num_targets
    want = mirror_windows(inputs, flip, cfg)
    for name in ("nodes", "ped_dynamics", "ego_dynamics"):
        np.testing.assert_array_equal(getattr(mirrored, name), getattr(want, name))
    rotated = augmenter(Augmentation.ROTATION, cfg)(inputs, np.random.default_rng(4))
    angles = np.random.default_rng(4).uniform(0.0, 2 * np.pi, inputs.num_targets)
    np.testing.assert_array_equal(rotated.ped_dynamics, rotate_windows(inputs, angles, cfg).ped_dynamics)


@pytest.mark.parametrize(
    "change", [{"relative_xy": RelativeXY.UNIT}, {"dynamics_frame": DynamicsFrame.GLOBAL}], ids=["abs-xy", "global"]
)
def test_the_augmenter_refuses_inputs_it_cannot_move_exactly(change):
    cfg = dataclasses.replace(PreprocessConfig(dynamics_frame=DynamicsFrame.TARGET_RELATIVE), **change)
    with pytest.raises(GraphsimInputError, match="mirror augmentation needs relative_xy 'signed' and target_relative"):
        augmenter(Augmentation.MIRROR, cfg)
