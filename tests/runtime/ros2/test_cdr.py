"""CDR of the ROS 2 messages graphsim reads and writes, against two independent codecs."""

import math
import re
import struct

import numpy as np
import pytest
import zenoh.ext
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap_ros2._dynamic import serialize_dynamic
from rosbags.typesys import Stores, get_typestore

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.mcap_log import iter_tracks
from graphsim.runtime.preprocessing.tracks import fields_of_proto, validated_frame
from graphsim.runtime.proto import pb
from graphsim.runtime.ros2 import cdr, cdr_rows, convert, types
from graphsim.runtime.ros2.rmw_zenoh import endpoint_token, node_token, rmw_attachment, topic_key
from tests.runtime.ros2.helpers import odometry_dict, tracked_objects_dict
from tests.runtime.ros2.test_annotate import DEMO


@pytest.fixture(scope="module")
def frames():
    return list(iter_tracks(DEMO))[::20]


def encoder(typename):
    return serialize_dynamic(typename, types.msgdef(typename))[typename]


@pytest.mark.parametrize(
    "typename",
    ["std_msgs/msg/Header", "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage", "geometry_msgs/msg/Polygon"],
)
def test_shipped_standard_definitions_hash_as_the_jazzy_ones(typename):
    assert types.type_hash(typename) == get_typestore(Stores.ROS2_JAZZY).hash_rihs01(typename)


def test_rmw_zenoh_names_keys_tokens_and_attachment():
    assert types.dds_type_name(types.TRACKED_OBJECTS) == "autoware_perception_msgs::msg::dds_::TrackedObjects_"
    key = topic_key(3, "/perception/object_recognition/tracking/objects", types.TRACKED_OBJECTS, None)
    assert (
        key == "3/perception/object_recognition/tracking/objects/autoware_perception_msgs::msg::dds_::TrackedObjects_/*"
    )
    h = types.type_hash(types.CROSSING_PREDICTIONS)
    assert h.startswith("RIHS01_") and len(h) == 7 + 64
    assert node_token(0, "abc", 4, "n") == "@ros2_lv/0/abc/4/4/NN/%/%/n"
    assert endpoint_token(0, "abc", 4, 9, "MP", "n", "/graphsim/crossing", types.CROSSING_PREDICTIONS) == (
        f"@ros2_lv/0/abc/4/9/MP/%/%/n/%graphsim%crossing/graphsim_msgs::msg::dds_::CrossingPredictions_/{h}/::,:,:,:,,"
    )
    gid = bytes(range(16))
    want = zenoh.ext.z_serialize((zenoh.ext.Int64(7), zenoh.ext.Int64(-5), gid)).to_bytes()
    assert rmw_attachment(7, -5, gid) == want


def test_fast_decoder_agrees_with_the_typestore_on_independently_encoded_bytes(frames):
    enc = encoder(types.TRACKED_OBJECTS)
    for k, fr in enumerate(frames):
        data = enc(tracked_objects_dict(fr, footprint=k % 2 == 1))
        fast = cdr_rows.decode_tracked_objects(data)
        generic = convert.rows_of_message(types.deserialize(data, types.TRACKED_OBJECTS))
        assert fast == generic
        stamp, frame_id, rows = fast
        assert stamp == fr.timestamp_ns and frame_id == "map" and len(rows) == len(fr.objects)
        assert [r.uuid for r in rows] == [convert.uuid_of_track(o.track_id) for o in fr.objects]
        assert {r.label for r in rows} <= {convert.PEDESTRIAN, convert.CAR, convert.BICYCLE, convert.UNKNOWN}


def test_frames_decode_back_to_the_graphsim_frame(frames):
    enc_t, enc_o = encoder(types.TRACKED_OBJECTS), encoder(types.ODOMETRY)
    for k, fr in enumerate(frames):
        ego = cdr.decode_odometry(enc_o(odometry_dict(fr)))
        options = convert.EgoOptions(track_id=fr.ego.track_id, length_m=fr.ego.length, width_m=fr.ego.width)
        msg = convert.to_proto(
            cdr.decode_tracked_arrays(enc_t(tracked_objects_dict(fr, k % 2 == 0))), ego, options, "x"
        )
        for a, b in zip([fr.ego, *fr.objects], [msg.ego, *msg.objects], strict=True):
            assert b.track_id == (a.track_id if a is fr.ego else convert.uuid_of_track(a.track_id).hex())
            assert b.category == a.category
            assert (b.x, b.y, b.z) == (a.x, a.y, a.z)
            assert np.remainder(b.yaw - a.yaw + np.pi, 2 * np.pi) - np.pi == pytest.approx(0, abs=1e-12)
            assert (b.vx, b.vy) == pytest.approx((a.vx, a.vy), abs=1e-9)
            assert (b.length, b.width) == pytest.approx((a.length, a.width), abs=1e-6)  # float32 footprints


def test_truncated_messages_are_named_input_errors(frames):
    data = encoder(types.TRACKED_OBJECTS)(tracked_objects_dict(frames[1], footprint=True))
    cuts = sorted({*range(0, 200), *range(0, len(data) - 1, 97), len(data) - 1})
    for cut in cuts:
        for decode in (cdr_rows.decode_tracked_objects, cdr.decode_tracked_arrays):
            with pytest.raises(
                GraphsimInputError,
                match=r"tracks: (truncated CDR in (header|object \d+)|.*overrun|.*cannot fit|.*string|.*shorter)",
            ):
                decode(data[:cut], "tracks")
    odom = encoder(types.ODOMETRY)(odometry_dict(frames[1]))
    for cut in range(0, len(odom) - 1, 5):
        with pytest.raises(GraphsimInputError, match="odom"):
            cdr.decode_odometry(odom[:cut], "odom")


def test_big_endian_payloads_decode_too(frames):
    msg = convert.tracked_objects_message(frames[2])
    little = types.serialize(msg, types.TRACKED_OBJECTS)
    big = bytes(types.typestore().serialize_cdr(msg, types.TRACKED_OBJECTS, little_endian=False))
    assert big[:2] == b"\x00\x00" and cdr_rows.decode_tracked_objects(big) == cdr_rows.decode_tracked_objects(little)
    assert_same_arrays(cdr.decode_tracked_arrays(big), cdr.decode_tracked_arrays(little))


def test_predictions_encoder_writes_what_the_generic_encoders_write():
    peds = [(bytes(range(k, k + 16)), 0.125 * k, k % 2 == 0) for k in range(5)]
    msg = {
        "header": {"stamp": {"sec": 12, "nanosec": 34}, "frame_id": "map"},
        "model_id": "graphsim-x",
        "pedestrians": [{"object_id": {"uuid": list(u)}, "probability": p, "crossing": c} for u, p, c in peds],
    }
    ours = cdr.encode_crossing_predictions(12_000_000_034, "map", "graphsim-x", peds)
    assert ours == encoder(types.CROSSING_PREDICTIONS)(msg)
    back = types.deserialize(ours, types.CROSSING_PREDICTIONS)
    assert [bytes(p.object_id.uuid) for p in back.pedestrians] == [u for u, _, _ in peds]
    assert struct.unpack_from("<iI", ours, 4) == (12, 34)


ARRAY_FIELDS = (
    "uuid",
    "label",
    "position_m",
    "orientation",
    "twist_linear_mps",
    "shape_type",
    "footprint_points",
    "footprint_extent_m",
    "dimensions_m",
)


def assert_same_arrays(a: cdr.TrackedArrays, b: cdr.TrackedArrays) -> None:
    assert (a.stamp_ns, a.frame_id) == (b.stamp_ns, b.frame_id)
    for name in ARRAY_FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), name


def reference_arrays(data: bytes) -> cdr.TrackedArrays:
    return cdr_rows.arrays_of_rows(*cdr_rows.decode_tracked_objects(data))


def _vary(message: dict, layout: str, frame_id: str) -> dict:
    """The message with its objects' classification / footprint counts set by ``layout``."""
    message = {**message, "header": {**message["header"], "frame_id": frame_id}}
    for k, obj in enumerate(message["objects"]):
        if layout == "one_class":
            obj["classification"] = obj["classification"][1:]
        elif layout == "mixed":  # counts change from object to object: no common stride
            obj["classification"] = obj["classification"][: 1 + k % 3]
            if k % 4 == 1:
                pts = [{"x": 0.5 * j - 1.0, "y": (-1.0) ** j * 0.25 * k, "z": 0.0} for j in range(1 + k % 3)]
                obj["shape"] = {"type": 2, "footprint": {"points": pts}, "dimensions": obj["shape"]["dimensions"]}
            if k % 5 == 2:
                obj["shape"] = {**obj["shape"], "type": 1}
    return message


@pytest.mark.parametrize("layout", ["two_classes", "one_class", "mixed"])
@pytest.mark.parametrize("frame_id", ["map", "", "map_frame", "/a"])
def test_vectorised_decoder_equals_the_reference_on_encoded_messages(frames, layout, frame_id):
    enc = encoder(types.TRACKED_OBJECTS)
    for k, fr in enumerate(frames):
        data = enc(_vary(tracked_objects_dict(fr, footprint=k % 3 == 1), layout, frame_id))
        got = cdr.decode_tracked_arrays(data)
        assert_same_arrays(got, reference_arrays(data))
        assert got.num_objects == len(fr.objects) and got.frame_id == frame_id


def test_vectorised_encoder_writes_the_reference_frame(frames):
    """tracks_pb_bytes (all objects at once) against the module docstring's mapping applied row by row."""
    enc_t, enc_o = encoder(types.TRACKED_OBJECTS), encoder(types.ODOMETRY)
    for k, fr in enumerate(frames):
        data = enc_t(_vary(tracked_objects_dict(fr, footprint=k % 2 == 1), "mixed", "map"))
        ego = cdr.decode_odometry(enc_o(odometry_dict(fr)))
        options = convert.EgoOptions()
        got = convert.to_proto(cdr.decode_tracked_arrays(data), ego, options, "x")
        stamp, frame_id, rows = cdr_rows.decode_tracked_objects(data)
        assert (got.timestamp_ns, got.frame_id, got.ego.track_id) == (stamp, frame_id, "ego")
        assert len(got.objects) == len(rows)
        for o, r in zip(got.objects, rows, strict=True):
            qx, qy, qz, qw = r.orientation
            yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
            lx, ly, _ = r.twist_linear_mps
            dx, dy, dz = r.dimensions_m
            if r.shape_type == convert.SHAPE_CYLINDER:
                size = (dx, dx)
            elif r.shape_type == convert.SHAPE_POLYGON and r.footprint_m:
                xs, ys = zip(*r.footprint_m, strict=True)
                size = (max(xs) - min(xs), max(ys) - min(ys))
            else:
                size = (dx, dy)
            assert o.track_id == r.uuid.hex()
            assert o.category == convert.CATEGORY_OF_LABEL.get(r.label, pb.OTHER)
            assert (o.x, o.y, o.z, o.length, o.width, o.height) == (*r.position_m, *size, dz)
            # the same formulas through numpy and through math: equal up to libm rounding
            assert (o.yaw, o.vx, o.vy) == pytest.approx(
                (yaw, math.cos(yaw) * lx - math.sin(yaw) * ly, math.sin(yaw) * lx + math.cos(yaw) * ly),
                rel=1e-12,
                abs=1e-12,
            )


_float = st.floats(width=32, allow_nan=True, allow_infinity=True)
_double = st.floats(allow_nan=True, allow_infinity=True)


@st.composite
def _random_tracked_objects(draw) -> dict:
    def vec(keys: str, value=_double) -> dict:
        return {k: draw(value) for k in keys}

    objects = []
    for _ in range(draw(st.integers(0, 7))):
        n_pts = draw(st.integers(0, 4))
        objects.append(
            {
                "object_id": {"uuid": draw(st.lists(st.integers(0, 255), min_size=16, max_size=16))},
                "existence_probability": draw(_float),
                "classification": [
                    {"label": draw(st.integers(0, 255)), "probability": draw(_float)}
                    for _ in range(draw(st.integers(0, 3)))
                ],
                "kinematics": {
                    "pose_with_covariance": {
                        "pose": {"position": vec("xyz"), "orientation": vec("xyzw")},
                        "covariance": [0.0] * 36,
                    },
                    "orientation_availability": draw(st.integers(0, 2)),
                    "twist_with_covariance": {
                        "twist": {"linear": vec("xyz"), "angular": vec("xyz")},
                        "covariance": [0.0] * 36,
                    },
                    "acceleration_with_covariance": {
                        "accel": {"linear": vec("xyz"), "angular": vec("xyz")},
                        "covariance": [0.0] * 36,
                    },
                    "is_stationary": draw(st.booleans()),
                },
                "shape": {
                    "type": draw(st.integers(0, 3)),
                    "footprint": {"points": [vec("xyz", _float) for _ in range(n_pts)]},
                    "dimensions": vec("xyz"),
                },
            }
        )
    stamp = {"sec": draw(st.integers(-(2**31), 2**31 - 1)), "nanosec": draw(st.integers(0, 2**32 - 1))}
    frame_id = draw(st.text(st.characters(min_codepoint=33, max_codepoint=126), max_size=9))
    return {"header": {"stamp": stamp, "frame_id": frame_id}, "objects": objects}


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(message=_random_tracked_objects(), big_endian=st.booleans())
def test_vectorised_decoder_equals_the_reference_on_random_messages(message, big_endian):
    data = encoder(types.TRACKED_OBJECTS)(message)
    if big_endian:
        msg = types.deserialize(data, types.TRACKED_OBJECTS)
        data = bytes(types.typestore().serialize_cdr(msg, types.TRACKED_OBJECTS, little_endian=False))
    assert_same_arrays(cdr.decode_tracked_arrays(data), reference_arrays(data))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(message=_random_tracked_objects())
def test_frame_fields_equal_the_protobuf_frame_on_random_messages(message):
    """The stream's direct path (CDR -> frame fields) against the protobuf one (CDR -> graphsim.v1 -> fields):
    the same fields bit for bit, and the same frame or the same refusal once validated."""
    tracked = cdr.decode_tracked_arrays(encoder(types.TRACKED_OBJECTS)(message))
    ego = cdr.PoseStamp(tracked.stamp_ns, "map", "base_link", (1.5, -2.0, 0.0), (0.0, 0.0, 0.6, 0.8), (3.0, 0.5, 0.0))
    options = convert.EgoOptions(track_id="ego0", length_m=4.0, width_m=2.0)
    try:
        via_pb = fields_of_proto(convert.to_proto(tracked, ego, options, "x"))
    except GraphsimInputError as exc:
        with pytest.raises(GraphsimInputError, match=re.escape(str(exc))):
            convert.tracks_fields(tracked, ego, options, "x")
        assert tracked.stamp_ns < 0
        return
    got = convert.tracks_fields(tracked, ego, options, "x")
    assert (got.timestamp_ns, got.track_ids) == (via_pb.timestamp_ns, via_pb.track_ids)
    assert list(got.category[1:]) == list(via_pb.category[1:])
    assert got.values.tobytes() == via_pb.values.tobytes()
    outcomes = []
    for fields in (got, via_pb):
        try:
            f = validated_frame(fields)
            outcomes.append(
                (f.track_ids, f.category.tobytes(), f.xy_m.tobytes(), f.yaw_rad.tobytes(), f.size_m.tobytes())
            )
        except GraphsimInputError as exc:
            outcomes.append(str(exc))
    assert outcomes[0] == outcomes[1]


def _tf_dict(transforms: list[tuple[int, str, str, tuple, tuple]]) -> dict:
    return {
        "transforms": [
            {
                "header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": parent},
                "child_frame_id": child,
                "transform": {
                    "translation": dict(zip("xyz", xyz, strict=True)),
                    "rotation": dict(zip("xyzw", q, strict=True)),
                },
            }
            for t, parent, child, xyz, q in transforms
        ]
    }


def test_tf_decoder_agrees_with_the_typestore():
    transforms = [
        (1_500_000_001, "map", "base_link", (1.0, -2.0, 0.5), (0.0, 0.0, 0.6, 0.8)),
        (1_500_000_002, "base_link", "lidar", (0.1, 0.0, 1.9), (0.0, 0.0, 0.0, 1.0)),
        (1_500_000_003, "/map", "/base_link", (3.0, 4.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
        (1_500_000_004, "map_with_a_long_name", "x", (0.25, 0.5, 0.75), (0.5, 0.5, 0.5, 0.5)),
    ]
    data = encoder(types.TF_MESSAGE)(_tf_dict(transforms))
    got = cdr.decode_tf_message(data)
    assert [(p.frame_id, p.child_frame_id) for p in got] == [
        ("map", "base_link"),
        ("base_link", "lidar"),
        ("map", "base_link"),
        ("map_with_a_long_name", "x"),
    ]
    message = types.deserialize(data, types.TF_MESSAGE)
    assert [p for p in got if (p.frame_id, p.child_frame_id) == ("map", "base_link")] == convert.poses_of_tf_message(
        message, "map", "base_link"
    )
    assert got[3].position_m == (0.25, 0.5, 0.75) and got[3].orientation == (0.5, 0.5, 0.5, 0.5)
    assert all(p.twist_linear_mps == (0.0, 0.0, 0.0) for p in got)
    assert cdr.decode_tf_message(encoder(types.TF_MESSAGE)({"transforms": []})) == []
    for cut in range(0, len(data) - 1, 3):
        with pytest.raises(GraphsimInputError, match="tf: "):
            cdr.decode_tf_message(data[:cut], "tf")
