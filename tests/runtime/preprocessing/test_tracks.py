import math

import numpy as np
import pytest

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.tracks import MAX_ABS_COORDINATE_M, Category, frame_from_proto, window_from_frames
from graphsim.runtime.proto import pb
from tests.runtime.helpers import frame, obj


def test_frame_from_proto_puts_the_ego_first():
    f = frame_from_proto(frame(100, (1.0, 2.0), [obj("p1", pb.PEDESTRIAN, 5.0, 6.0, length=0.4)]))
    assert f.track_ids == ("ego", "p1")
    assert f.category.tolist() == [Category.VEHICLE, Category.PEDESTRIAN]
    np.testing.assert_array_equal(f.xy_m, [[1.0, 2.0], [5.0, 6.0]])
    np.testing.assert_array_equal(f.size_m[1], [0.4, 0.5])


@pytest.mark.parametrize(
    ("objects", "fragment"),
    [
        ([obj("p1", pb.PEDESTRIAN, math.nan, 0.0)], "'p1' has non-finite field 'x'"),
        ([obj("p1", pb.PEDESTRIAN, 0.0, math.inf)], "'p1' has non-finite field 'y'"),
        ([obj("p1", pb.PEDESTRIAN, 0.0, 0.0, yaw=math.nan)], "'p1' has non-finite field 'yaw'"),
        ([obj("p1", 0, 0.0, 0.0)], "'p1' has unknown field 'category'"),
        ([obj("p1", 9, 0.0, 0.0)], "'p1' has unknown field 'category'"),
        ([obj("p1", pb.PEDESTRIAN, 0.0, 0.0), obj("p1", pb.VEHICLE, 1.0, 0.0)], "duplicate field 'track_id' 'p1'"),
        ([obj("ego", pb.PEDESTRIAN, 0.0, 0.0)], "duplicate field 'track_id' 'ego'"),
        ([obj("p1", pb.PEDESTRIAN, 0.0, 0.0, length=-1.0)], "'p1' has a negative"),
        ([obj("p1", pb.PEDESTRIAN, 1e300, 0.0)], "'p1' field 'x' = 1e\\+300 is beyond the bound of 1e\\+06 m"),
        ([obj("p1", pb.PEDESTRIAN, 0.0, -2e6)], "'p1' field 'y' = -2e\\+06 is beyond the bound"),
        ([obj("p1", pb.PEDESTRIAN, 0.0, 0.0, length=1e30)], "'p1' field 'length' = 1e\\+30 is beyond"),
    ],
    ids=[
        "nan-x",
        "inf-y",
        "nan-yaw",
        "unspecified-category",
        "unknown-category",
        "duplicate-id",
        "ego-id",
        "neg-size",
        "huge-x",
        "far-y",
        "huge-length",
    ],
)
def test_bad_frames_raise_one_clear_error(objects, fragment):
    with pytest.raises(GraphsimInputError, match=fragment):
        frame_from_proto(frame(7, (0.0, 0.0), objects))


def test_coordinates_at_the_bound_are_accepted_and_the_ego_is_checked_too():
    edge = frame_from_proto(frame(7, (MAX_ABS_COORDINATE_M, -MAX_ABS_COORDINATE_M), [obj("p1", pb.PEDESTRIAN, 0, 0)]))
    assert edge.xy_m[0].tolist() == [MAX_ABS_COORDINATE_M, -MAX_ABS_COORDINATE_M]
    with pytest.raises(GraphsimInputError, match="track 'ego' field 'x'"):
        frame_from_proto(frame(7, (1e300, 0.0), []))


def test_missing_ego_is_an_error():
    with pytest.raises(GraphsimInputError, match="'ego' is missing"):
        frame_from_proto(pb.TrackedObjects(timestamp_ns=1))


def test_a_timestamp_beyond_int64_is_an_error():
    with pytest.raises(GraphsimInputError, match="'timestamp_ns' exceeds"):
        frame_from_proto(frame(2**63, (0.0, 0.0), []))
    assert frame_from_proto(frame(2**63 - 1, (0.0, 0.0), [])).timestamp_ns == 2**63 - 1


def test_object_cap_is_enforced():
    msg = frame(1, (0.0, 0.0), [obj(f"p{i}", pb.PEDESTRIAN, i, 0.0) for i in range(11)])
    with pytest.raises(GraphsimInputError, match="exceed the cap of 10"):
        frame_from_proto(msg, max_objects=10)


def test_window_aligns_tracks_and_marks_absence():
    frames = [
        frame_from_proto(frame(0, (0.0, 0.0), [obj("a", pb.PEDESTRIAN, 1.0, 0.0)])),
        frame_from_proto(frame(100, (1.0, 0.0), [obj("b", pb.VEHICLE, 9.0, 0.0), obj("a", pb.PEDESTRIAN, 2.0, 0.0)])),
    ]
    w = window_from_frames(frames)
    assert w.track_ids == ("ego", "a", "b")
    np.testing.assert_array_equal(w.present, [[True, True, False], [True, True, True]])
    np.testing.assert_array_equal(w.xy_m[1, 1], [2.0, 0.0])
    np.testing.assert_array_equal(w.xy_m[0, 2], [0.0, 0.0])


@pytest.mark.parametrize("times", [[0, 0], [100, 50]], ids=["repeated", "decreasing"])
def test_window_rejects_non_increasing_timestamps(times):
    frames = [frame_from_proto(frame(t, (0.0, 0.0), [])) for t in times]
    with pytest.raises(GraphsimInputError, match="not strictly increasing"):
        window_from_frames(frames)


def test_window_rejects_short_input():
    with pytest.raises(GraphsimInputError, match="needs at least 5"):
        window_from_frames([frame_from_proto(frame(0, (0.0, 0.0), []))], min_frames=5)
