"""CDR of the ROS 2 messages graphsim reads and writes, against two independent codecs."""

import struct

import numpy as np
import pytest
import zenoh.ext
from mcap_ros2._dynamic import serialize_dynamic
from rosbags.typesys import Stores, get_typestore

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.mcap_log import iter_tracks
from graphsim.runtime.ros2 import cdr, convert, types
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
        fast = cdr.decode_tracked_objects(data)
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
            *cdr.decode_tracked_objects(enc_t(tracked_objects_dict(fr, k % 2 == 0))), ego, options, "x"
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
        with pytest.raises(
            GraphsimInputError,
            match=r"tracks: (truncated CDR in (header|object \d+)|.*overrun|.*cannot fit|.*string|.*shorter)",
        ):
            cdr.decode_tracked_objects(data[:cut], "tracks")
    odom = encoder(types.ODOMETRY)(odometry_dict(frames[1]))
    for cut in range(0, len(odom) - 1, 5):
        with pytest.raises(GraphsimInputError, match="odom"):
            cdr.decode_odometry(odom[:cut], "odom")


def test_big_endian_payloads_decode_too(frames):
    msg = convert.tracked_objects_message(frames[2])
    little = types.serialize(msg, types.TRACKED_OBJECTS)
    big = bytes(types.typestore().serialize_cdr(msg, types.TRACKED_OBJECTS, little_endian=False))
    assert big[:2] == b"\x00\x00" and cdr.decode_tracked_objects(big) == cdr.decode_tracked_objects(little)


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
