"""graphsim-stream --ros2 and graphsim replay --ros2 over real zenoh sessions on loopback."""

import json
import math
import struct
import threading
from pathlib import Path

import pytest
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from graphsim.runtime.apps.annotate import annotate_file
from graphsim.runtime.apps.cli import main
from graphsim.runtime.apps.stream import StreamServer
from graphsim.runtime.apps.stream_config import AnswerPolicy, StreamConfig
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.io.mcap_log import TOPIC_CROSSING, iter_log, iter_tracks, read_map
from graphsim.runtime.io.zenoh_keys import declare_publisher, open_session
from graphsim.runtime.ros2 import types
from graphsim.runtime.ros2.lanelet2 import read_lanelet2
from graphsim.runtime.ros2.options import TOPIC_ROS2_CROSSING, EgoSource
from graphsim.runtime.ros2.rmw_zenoh import Ros2StreamAdapter, Ros2StreamOptions, replay_ros2, topic_key
from tests.runtime.ros2.helpers import (
    ODOM,
    TRACKS,
    odometry_dict,
    ros2_ids,
    same_scene,
    tracked_objects_dict,
    write_bag,
)
from tests.runtime.zenoh_helpers import free_tcp_port, loopback_settings, status, wait_until

DEMO = Path(__file__).resolve().parents[3] / "runtime" / "data" / "demo.mcap"
PREDICTIONS_KEY = topic_key(
    0, TOPIC_ROS2_CROSSING, types.CROSSING_PREDICTIONS, types.type_hash(types.CROSSING_PREDICTIONS)
)


EGO_WAIT_S = 30.0  # how long a frame waits for its ego pose in the annotate comparisons


@pytest.fixture(scope="module")
def predictor():
    return Predictor()


def annotated_probabilities(log: Path, out: Path, predictor: Predictor) -> dict[int, dict[str, float]]:
    """``graphsim annotate``'s probabilities of ``log``: per frame stamp, per track id."""
    annotate_file(log, out, predictor=predictor)
    return {
        m.message.timestamp_ns: {p.track_id: p.probability for p in m.message.pedestrians}
        for m in iter_log(out, topics=[TOPIC_CROSSING])
    }


def answered_probabilities(answers: list) -> dict[int, dict[str, float]]:
    """The ROS 2 answers' probabilities: per frame stamp, per object uuid (hex, the track id)."""
    return {
        a.header.stamp.sec * 1_000_000_000 + a.header.stamp.nanosec: {
            bytes(p.object_id.uuid).hex(): p.probability for p in a.pedestrians
        }
        for a in answers
    }


def assert_answers_match(answers: list, expected: dict[int, dict[str, float]], min_predictions: int) -> None:
    """The ROS 2 answers give annotate's probabilities: the same frames, the same pedestrians, each to
    1e-5, and at least ``min_predictions`` of them (so the comparison is not empty)."""
    got = answered_probabilities(answers)
    assert got.keys() == expected.keys()
    for stamp, probs in expected.items():
        assert got[stamp].keys() == probs.keys(), (stamp, set(got[stamp]) ^ set(probs), len(got[stamp]), len(probs))
        assert got[stamp] == pytest.approx(probs, abs=1e-5)
    assert sum(len(p) for p in expected.values()) > min_predictions


class RosListener:
    """A second loopback session: subscribes the predictions' rmw_zenoh key, decodes from the msgdef."""

    def __init__(self, port: int) -> None:
        self.session = open_session(loopback_settings(port, listen=False))
        self.decode = generate_dynamic(types.CROSSING_PREDICTIONS, types.msgdef(types.CROSSING_PREDICTIONS))[
            types.CROSSING_PREDICTIONS
        ]
        self.lock = threading.Lock()
        self.answers: list = []
        self.attachments: list[bytes] = []
        self.sub = self.session.declare_subscriber(PREDICTIONS_KEY, self._on)

    def _on(self, sample) -> None:
        with self.lock:
            self.answers.append(self.decode(sample.payload.to_bytes()))
            self.attachments.append(sample.attachment.to_bytes())

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def _matched_publishers(session, ego_topic: str, ego_type: str) -> tuple:
    """Publishers of the tracks topic and of ``ego_topic`` (ROS 2 type ``ego_type``), once the stream
    subscribes to both."""
    h = types.type_hash
    tracks_pub = declare_publisher(session, topic_key(0, TRACKS, types.TRACKED_OBJECTS, h(types.TRACKED_OBJECTS)))
    ego_pub = declare_publisher(session, topic_key(0, ego_topic, ego_type, h(ego_type)))
    assert wait_until(lambda: tracks_pub.matching_status.matching and ego_pub.matching_status.matching)
    return tracks_pub, ego_pub


def test_replayed_bag_through_the_ros2_stream_matches_annotate(tmp_path, predictor, capsys):
    frames = list(iter_tracks(DEMO))[:40]
    log, bag, osm = same_scene(tmp_path, frames, read_map(DEMO))
    expected = annotated_probabilities(log, tmp_path / "v1.mcap", predictor)
    port = free_tcp_port()
    # Each frame's ego pose is sent before it, but a loaded machine can deliver it later than the
    # default wait: a frame answered with the previous pose would differ from annotate's answer.
    # (The test's publishers block rather than drop, as graphsim's own do, for the same reason.)
    adapter = Ros2StreamAdapter(Ros2StreamOptions(ego_wait_s=EGO_WAIT_S))
    server = StreamServer(
        # every frame answered, as annotate answers them: a 20x replay outruns newest-only answers,
        # the waiting-frame cap and the freshness bound, which this comparison is not about
        StreamConfig(
            zenoh=loopback_settings(port, listen=True),
            answer_policy=AnswerPolicy.EVERY,
            max_waiting_frames=64,
            max_answer_age_ms=600_000.0,
        ),
        predictor,
        read_lanelet2(osm),
        adapter,
    )
    server.start()
    listener = RosListener(port)
    try:
        assert wait_until(lambda: status(listener.session, "graphsim/status") is not None)
        tokens = [str(r.ok.key_expr) for r in listener.session.liveliness().get("@ros2_lv/0/**", timeout=2.0) if r.ok]
        zid = str(server._session.info.zid())
        assert f"@ros2_lv/0/{zid}/0/0/NN/%/%/graphsim_stream" in tokens
        tracks_token = (
            f"@ros2_lv/0/{zid}/0/1/MS/%/%/graphsim_stream/%perception%object_recognition%tracking%objects/"
            f"autoware_perception_msgs::msg::dds_::TrackedObjects_/{types.type_hash(types.TRACKED_OBJECTS)}/::,:,:,:,,"
        )
        assert tracks_token in tokens
        connect = ["--connect", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting", "--no-gossip"]
        assert main(["replay", str(bag), "--ros2", "--speed", "20", "--no-progress", *connect]) == 0
        summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert summary["frames"] == 40 and summary["ego_messages"] == summary["ego_poses"] == 40
        assert summary["subscriber_matched"]
        assert wait_until(lambda: len(listener.answers) == 40)
        # an answer is counted just after it is put: the listener may see it first
        assert wait_until(lambda: status(listener.session, "graphsim/status")["predictions_published"] == 40)
        s = status(listener.session, "graphsim/status")
        assert s["frames_received"] == 40 and s["predictions_published"] == 40 and s["dropped_total"] == 0
        tokens = [str(r.ok.key_expr) for r in listener.session.liveliness().get("@ros2_lv/0/**", timeout=2.0) if r.ok]
        assert any(
            t.startswith(f"@ros2_lv/0/{zid}/0/") and "/MP/%/%/graphsim_stream/%graphsim%crossing/" in t for t in tokens
        )
    finally:
        listener.close()
        server.stop()
    assert_answers_match(listener.answers, expected, 50)
    sequences = [struct.unpack_from("<q", a)[0] for a in listener.attachments]
    assert sorted(sequences) == list(range(1, 41))
    assert all(len(a) == 8 + 8 + 1 + 16 and a[16] == 16 for a in listener.attachments)


def test_bad_ros2_payloads_are_counted_and_the_stream_goes_on(tmp_path, predictor):
    frames = ros2_ids(list(iter_tracks(DEMO))[:12])
    _log, _bag, osm = same_scene(tmp_path, frames, read_map(DEMO))
    enc_t = serialize_dynamic(types.TRACKED_OBJECTS, types.msgdef(types.TRACKED_OBJECTS))[types.TRACKED_OBJECTS]
    enc_o = serialize_dynamic(types.ODOMETRY, types.msgdef(types.ODOMETRY))[types.ODOMETRY]
    port = free_tcp_port()
    adapter = Ros2StreamAdapter(Ros2StreamOptions())
    # every frame answered: the burst below is about counting bad payloads, not newest-only answers
    config = StreamConfig(
        zenoh=loopback_settings(port, listen=True),
        answer_policy=AnswerPolicy.EVERY,
        max_waiting_frames=64,
        max_answer_age_ms=600_000.0,
    )
    server = StreamServer(config, predictor, read_lanelet2(osm), adapter)
    server.start()
    listener = RosListener(port)
    try:
        assert wait_until(lambda: status(listener.session, "graphsim/status") is not None)
        s = listener.session
        tracks_pub, odom_pub = _matched_publishers(s, ODOM, types.ODOMETRY)
        tracks_pub.put(enc_t(tracked_objects_dict(frames[0])))  # no ego at all: malformed after the ego wait
        assert wait_until(lambda: status(s, "graphsim/status")["dropped_total"] == 1)
        for i, fr in enumerate(frames[1:], start=1):
            odom_pub.put(enc_o(odometry_dict(fr)))
            data = enc_t(tracked_objects_dict(fr))
            tracks_pub.put(data[: len(data) // 3] if i == 4 else data)  # truncated CDR
        odom_pub.put(b"\x00\x01\x00\x00\x01")  # truncated odometry
        tracks_pub.put(b"\x07\x07\x00\x00")  # unknown encapsulation
        assert wait_until(lambda: status(s, "graphsim/status")["frames_received"] == 13)
        assert wait_until(lambda: status(s, "graphsim/status")["dropped_total"] == 4)
        st = status(s, "graphsim/status")
        assert st["dropped"] == {"malformed": 4} and st["predictions_published"] == 10
        assert "unknown CDR encapsulation 0707" in st["last_error"]
        v = status(s, "graphsim/domain0/status")
        assert v["predictions_published"] == 10
        assert wait_until(lambda: len(listener.answers) == 10)
    finally:
        listener.close()
        server.stop()


def test_ros2_frames_enter_the_state_decoded_without_protobuf(tmp_path, predictor, monkeypatch):
    """The --ros2 path hands the state frame fields straight from CDR: with every protobuf frame
    parse and answer serialisation made to fail, every frame is still answered."""
    from graphsim.runtime.inference import state as state_module
    from graphsim.runtime.inference.state import VehicleState

    frames = ros2_ids(list(iter_tracks(DEMO))[:8])
    _log, _bag, osm = same_scene(tmp_path, frames, read_map(DEMO))
    enc_t = serialize_dynamic(types.TRACKED_OBJECTS, types.msgdef(types.TRACKED_OBJECTS))[types.TRACKED_OBJECTS]
    enc_o = serialize_dynamic(types.ODOMETRY, types.msgdef(types.ODOMETRY))[types.ODOMETRY]

    def no_protobuf(*_args, **_kwargs):
        raise AssertionError("a protobuf frame was built on the --ros2 path")

    entered = []
    accept_fields, finish = VehicleState.accept_fields, VehicleState.finish

    def counted_accept_fields(self, fields):
        entered.append(fields.timestamp_ns)
        return accept_fields(self, fields)

    def finish_unserialised(self, accepted, inputs, probs, serialise=True):
        if serialise:
            no_protobuf()
        return finish(self, accepted, inputs, probs, serialise)

    monkeypatch.setattr(VehicleState, "accept_bytes", no_protobuf)
    monkeypatch.setattr(state_module, "fields_of_proto", no_protobuf)
    monkeypatch.setattr(VehicleState, "accept_fields", counted_accept_fields)
    monkeypatch.setattr(VehicleState, "finish", finish_unserialised)
    port = free_tcp_port()
    config = StreamConfig(
        zenoh=loopback_settings(port, listen=True),
        answer_policy=AnswerPolicy.EVERY,
        max_waiting_frames=64,
        max_answer_age_ms=600_000.0,
    )
    server = StreamServer(
        config, predictor, read_lanelet2(osm), Ros2StreamAdapter(Ros2StreamOptions(ego_wait_s=EGO_WAIT_S))
    )
    server.start()
    listener = RosListener(port)
    try:
        s = listener.session
        assert wait_until(lambda: status(s, "graphsim/status") is not None)
        tracks_pub, odom_pub = _matched_publishers(s, ODOM, types.ODOMETRY)
        for fr in frames:
            odom_pub.put(enc_o(odometry_dict(fr)))
            tracks_pub.put(enc_t(tracked_objects_dict(fr)))
        assert wait_until(lambda: len(listener.answers) == len(frames))
        assert wait_until(lambda: status(s, "graphsim/status")["predictions_published"] == len(frames))
        st = status(s, "graphsim/status")
        assert st["dropped_total"] == 0, st
    finally:
        listener.close()
        server.stop()
    assert entered == [fr.timestamp_ns for fr in frames]
    assert sum(len(a.pedestrians) for a in listener.answers) > 0


def _tf_of(frame, child: str = "base_link", parent: str = "map") -> dict:
    """A TFMessage holding a sensor transform, then the frame's ego pose as parent -> child."""
    e, t = frame.ego, frame.timestamp_ns
    stamp = {"sec": t // 1_000_000_000, "nanosec": t % 1_000_000_000}

    def transform(p: str, c: str, xyz: tuple, yaw: float) -> dict:
        return {
            "header": {"stamp": stamp, "frame_id": p},
            "child_frame_id": c,
            "transform": {
                "translation": dict(zip("xyz", xyz, strict=True)),
                "rotation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)},
            },
        }

    return {
        "transforms": [
            transform("base_link", "lidar", (0.5, 0.0, 1.9), 0.3),  # not the ego: ignored
            transform(parent, child, (e.x, e.y, e.z), e.yaw),
        ]
    }


def _tf_ego_stream(port: int, predictor: Predictor, osm: Path, **options) -> StreamServer:
    """A --ros2 --ego-source tf stream listening on loopback ``port`` that answers every frame."""
    ros2 = Ros2StreamOptions(ego_source=EgoSource.TF, ego_topic="/tf", ego_wait_s=EGO_WAIT_S, **options)
    config = StreamConfig(
        zenoh=loopback_settings(port, listen=True),
        answer_policy=AnswerPolicy.EVERY,
        max_waiting_frames=64,
        max_answer_age_ms=600_000.0,
    )
    return StreamServer(config, predictor, read_lanelet2(osm), Ros2StreamAdapter(ros2))


def test_live_tf_ego_gives_the_predictions_annotate_gives(tmp_path, predictor):
    frames = ros2_ids(list(iter_tracks(DEMO))[:30])
    log, _bag, osm = same_scene(tmp_path, frames, read_map(DEMO))
    expected = annotated_probabilities(log, tmp_path / "v1.mcap", predictor)
    enc_t = serialize_dynamic(types.TRACKED_OBJECTS, types.msgdef(types.TRACKED_OBJECTS))[types.TRACKED_OBJECTS]
    enc_tf = serialize_dynamic(types.TF_MESSAGE, types.msgdef(types.TF_MESSAGE))[types.TF_MESSAGE]
    port = free_tcp_port()
    server = _tf_ego_stream(port, predictor, osm, ego_frame="base_link")
    server.start()
    listener = RosListener(port)
    try:
        s = listener.session
        assert wait_until(lambda: status(s, "graphsim/status") is not None)
        tokens = [str(r.ok.key_expr) for r in s.liveliness().get("@ros2_lv/0/**", timeout=2.0) if r.ok]
        zid = str(server._session.info.zid())
        assert (
            f"@ros2_lv/0/{zid}/0/2/MS/%/%/graphsim_stream/%tf/tf2_msgs::msg::dds_::TFMessage_/"
            f"{types.type_hash(types.TF_MESSAGE)}/::,:,:,:,,"
        ) in tokens
        tracks_pub, tf_pub = _matched_publishers(s, "/tf", types.TF_MESSAGE)
        for fr in frames:
            tf_pub.put(enc_tf(_tf_of(fr, child="other_car")))  # another vehicle's frame: no ego pose
            tf_pub.put(enc_tf(_tf_of(fr)))
            tracks_pub.put(enc_t(tracked_objects_dict(fr)))
        tf_pub.put(b"\x00\x01\x00\x00\x05\x00\x00\x00")  # 5 transforms promised, none there
        assert wait_until(lambda: len(listener.answers) == len(frames))
        assert wait_until(lambda: status(s, "graphsim/status")["predictions_published"] == len(frames))
        st = status(s, "graphsim/status")
        assert st["dropped_total"] == 1
        assert st["dropped"] == {"malformed": 1} and "TFMessage on '/tf'" in st["last_error"]
    finally:
        listener.close()
        server.stop()
    assert_answers_match(listener.answers, expected, 30)


def test_replayed_tf_bag_through_the_tf_ego_stream_matches_annotate(tmp_path, predictor, capsys):
    """graphsim replay --ros2 --ego-source tf of a bag without Odometry, onto a live --ego-source tf stream."""
    frames = ros2_ids(list(iter_tracks(DEMO))[:30])
    log, _bag, osm = same_scene(tmp_path, frames, read_map(DEMO))
    expected = annotated_probabilities(log, tmp_path / "v1.mcap", predictor)
    tf_msgdef = types.msgdef(types.TF_MESSAGE)
    tf = [("/tf", types.TF_MESSAGE, tf_msgdef, _tf_of(fr), fr.timestamp_ns - 1) for fr in frames]
    bag = write_bag(tmp_path / "tf_bag.mcap", frames, extra=tf, odometry=False)
    port = free_tcp_port()
    server = _tf_ego_stream(port, predictor, osm)
    server.start()
    listener = RosListener(port)
    try:
        assert wait_until(lambda: status(listener.session, "graphsim/status") is not None)
        connect = ["--connect", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting", "--no-gossip"]
        replay = ["replay", str(bag), "--ros2", "--ego-source", "tf", "--ego-frame", "base_link", "--speed", "20"]
        assert main([*replay, "--no-progress", *connect]) == 0
        summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert summary["frames"] == 30 and summary["ego_messages"] == summary["ego_poses"] == 30
        assert wait_until(lambda: len(listener.answers) == 30)
        assert wait_until(lambda: status(listener.session, "graphsim/status")["predictions_published"] == 30)
        st = status(listener.session, "graphsim/status")
        assert st["predictions_published"] == 30 and st["dropped_total"] == 0
    finally:
        listener.close()
        server.stop()
    assert_answers_match(listener.answers, expected, 30)


def test_replay_of_a_tf_bag_without_the_ego_frame_counts_no_ego_pose(tmp_path, caplog):
    frames = ros2_ids(list(iter_tracks(DEMO))[:3])
    tf = [("/tf", types.TF_MESSAGE, types.msgdef(types.TF_MESSAGE), _tf_of(fr), fr.timestamp_ns - 1) for fr in frames]
    bag = write_bag(tmp_path / "tf_bag.mcap", frames, extra=tf, odometry=False)
    options = Ros2StreamOptions(ego_source=EgoSource.TF, ego_topic="/tf", ego_frame="base_footprint")
    summary = replay_ros2(bag, loopback_settings(free_tcp_port(), listen=True), options, speed=100, wait_subscriber_s=0)
    assert (summary.frames, summary.ego_messages, summary.ego_poses) == (3, 3, 0)
    assert "a transform to 'base_footprint'" in caplog.text


def test_tf_ego_without_the_ego_transform_refuses_frames(tmp_path, predictor):
    frames = ros2_ids(list(iter_tracks(DEMO))[:3])
    _log, _bag, osm = same_scene(tmp_path, frames, read_map(DEMO))
    enc_t = serialize_dynamic(types.TRACKED_OBJECTS, types.msgdef(types.TRACKED_OBJECTS))[types.TRACKED_OBJECTS]
    enc_tf = serialize_dynamic(types.TF_MESSAGE, types.msgdef(types.TF_MESSAGE))[types.TF_MESSAGE]
    port = free_tcp_port()
    options = Ros2StreamOptions(ego_source=EgoSource.TF, ego_topic="/tf", ego_frame="base_footprint")
    server = StreamServer(
        StreamConfig(zenoh=loopback_settings(port, listen=True), answer_policy=AnswerPolicy.EVERY),
        predictor,
        read_lanelet2(osm),
        Ros2StreamAdapter(options),
    )
    server.start()
    listener = RosListener(port)
    try:
        s = listener.session
        assert wait_until(lambda: status(s, "graphsim/status") is not None)
        tracks_pub, tf_pub = _matched_publishers(s, "/tf", types.TF_MESSAGE)
        for fr in frames:
            tf_pub.put(enc_tf(_tf_of(fr)))  # map -> base_link only: not the configured ego frame
            tracks_pub.put(enc_t(tracked_objects_dict(fr)))
        assert wait_until(lambda: status(s, "graphsim/status")["dropped_total"] == len(frames))
        st = status(s, "graphsim/status")
        assert st["dropped"] == {"malformed": len(frames)} and st["predictions_published"] == 0
        assert "no ego pose on '/tf'" in st["last_error"]
    finally:
        listener.close()
        server.stop()


def test_stream_flags_choose_the_ego_source_and_its_key(tmp_path):
    import argparse

    from graphsim.runtime.apps.stream_cli import add_arguments
    from graphsim.runtime.ros2.stream_setup import ros2_adapter_and_map

    _log, _bag, osm = same_scene(tmp_path, list(iter_tracks(DEMO))[:1], read_map(DEMO))
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    odometry, _ = ros2_adapter_and_map(parser.parse_args(["--ros2", "--map", str(osm)]))
    tf, _ = ros2_adapter_and_map(parser.parse_args(["--ros2", "--map", str(osm), "--ego-source", "tf"]))
    renamed, _ = ros2_adapter_and_map(
        parser.parse_args(["--ros2", "--map", str(osm), "--ego-source", "tf", "--ego-topic", "/v/tf"])
    )
    assert "0/localization/kinematic_state/nav_msgs::msg::dds_::Odometry_/*" in odometry.subscriptions()
    assert "0/tf/tf2_msgs::msg::dds_::TFMessage_/*" in tf.subscriptions()
    assert tf.options.ego_source is EgoSource.TF and tf.options.ego_frame == "base_link"
    assert "0/v/tf/tf2_msgs::msg::dds_::TFMessage_/*" in renamed.subscriptions()
    assert tf.route("0/tf/tf2_msgs::msg::dds_::TFMessage_/RIHS01_x") == ("ego", "domain0")
    with pytest.raises(SystemExit):
        parser.parse_args(["--ros2", "--map", str(osm), "--ego-source", "gps"])


def test_a_corrupt_bag_fails_before_any_zenoh_session_opens(tmp_path, monkeypatch, capsys):
    bag = write_bag(tmp_path / "bag.mcap", ros2_ids(list(iter_tracks(DEMO))[:30]))
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bag.read_bytes()[: len(bag.read_bytes()) // 2])
    opened = []
    monkeypatch.setattr("graphsim.runtime.ros2.rmw_zenoh.open_session", lambda *a, **kw: opened.append(a))
    with pytest.raises(GraphsimInputError, match=r"broken\.mcap: corrupt or truncated mcap after \d+ messages"):
        replay_ros2(broken, loopback_settings(free_tcp_port(), listen=True), wait_subscriber_s=10.0)
    assert main(["replay", str(broken), "--ros2", "--no-progress", "--wait-subscriber-s", "10"]) == 2
    assert "broken.mcap: corrupt or truncated" in capsys.readouterr().err
    assert opened == []  # no session, so no wait for a subscriber
