"""graphsim annotate on ROS 2 bags: Autoware tracks in, graphsim_msgs/CrossingPredictions out."""

from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from graphsim.runtime.apps.annotate import annotate_file
from graphsim.runtime.apps.annotate_options import AnnotateOptions, BadFramePolicy
from graphsim.runtime.apps.cli import main
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.io.mcap_log import TOPIC_CROSSING, iter_log, iter_tracks, read_map
from graphsim.runtime.ros2 import types
from graphsim.runtime.ros2.options import TOPIC_GRAPHSIM_V1_CROSSING, TOPIC_ROS2_CROSSING, Ros2Options
from tests.runtime.ros2.helpers import ODOM, TRACKS, same_scene, write_bag

DEMO = Path(__file__).resolve().parents[3] / "runtime" / "data" / "demo.mcap"


@pytest.fixture(scope="module")
def predictor():
    return Predictor()


@pytest.fixture(scope="module")
def demo():
    return list(iter_tracks(DEMO))[:60], read_map(DEMO)


def ros2_predictions(path: Path) -> dict[int, dict[str, float]]:
    """{stamp_ns: {uuid hex: probability}} of the CrossingPredictions, decoded from the embedded schema."""
    out = {}
    with open(path, "rb") as f:
        for schema, channel, _message, decoded in make_reader(
            f, decoder_factories=[DecoderFactory()]
        ).iter_decoded_messages(topics=[TOPIC_ROS2_CROSSING]):
            assert schema.name == types.CROSSING_PREDICTIONS and schema.encoding == "ros2msg"
            assert channel.message_encoding == "cdr"
            stamp = decoded.header.stamp.sec * 1_000_000_000 + decoded.header.stamp.nanosec
            out[stamp] = {bytes(p.object_id.uuid).hex(): p.probability for p in decoded.pedestrians}
    return out


def v1_predictions(path: Path, topic: str) -> dict[int, dict[str, float]]:
    return {
        m.message.timestamp_ns: {p.track_id: p.probability for p in m.message.pedestrians}
        for m in iter_log(path, topics=[topic])
    }


def test_same_scene_in_both_encodings_gives_the_same_predictions(tmp_path, predictor, demo):
    frames, lane_map = demo
    log, bag, osm = same_scene(tmp_path, frames, lane_map)
    v1 = annotate_file(log, tmp_path / "v1_out.mcap", predictor=predictor)
    ros = annotate_file(
        bag,
        tmp_path / "ros_out.mcap",
        AnnotateOptions(ros2=Ros2Options(map_file=str(osm), graphsim_v1_topic=TOPIC_GRAPHSIM_V1_CROSSING)),
        predictor=predictor,
    )
    assert ros.frames == v1.frames == len(frames)
    assert ros.predictions == v1.predictions > 100
    expected = v1_predictions(tmp_path / "v1_out.mcap", TOPIC_CROSSING)
    got = ros2_predictions(tmp_path / "ros_out.mcap")
    also = v1_predictions(tmp_path / "ros_out.mcap", TOPIC_GRAPHSIM_V1_CROSSING)
    assert got.keys() == expected.keys() == also.keys()
    for stamp, probs in expected.items():
        assert got[stamp].keys() == probs.keys()
        for tid, p in probs.items():
            assert got[stamp][tid] == pytest.approx(p, abs=1e-5)
            assert also[stamp][tid] == got[stamp][tid]


def _raw_messages(path: Path) -> list[tuple[str, str, int, int, int, bytes]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        return [
            (c.topic, s.name if s else "", m.log_time, m.publish_time, m.sequence, m.data)
            for s, c, m in reader.iter_messages(log_time_order=False)
        ]


def test_annotated_bag_keeps_every_record_and_opens_in_rosbags(tmp_path, predictor, demo):
    from rosbags.highlevel import AnyReader

    frames, lane_map = demo
    _log, bag, osm = same_scene(tmp_path, frames[:30], lane_map)
    out = tmp_path / "out.mcap"
    annotate_file(bag, out, AnnotateOptions(ros2=Ros2Options(map_file=str(osm))), predictor=predictor)
    before = _raw_messages(bag)
    after = _raw_messages(out)
    kept = [m for m in after if m[0] != TOPIC_ROS2_CROSSING]
    assert kept == before  # bytes, times and sequence numbers, in order
    assert len(after) - len(kept) == 30
    with open(out, "rb") as f:
        assert make_reader(f).get_header().profile == "ros2"
    with AnyReader([out]) as reader:
        by_topic = {c.topic: c for c in reader.connections}
        assert by_topic[TOPIC_ROS2_CROSSING].msgtype == types.CROSSING_PREDICTIONS
        answers = [
            reader.deserialize(raw, c.msgtype)
            for c, _t, raw in reader.messages(connections=[by_topic[TOPIC_ROS2_CROSSING]])
        ]
        originals = [raw for _c, _t, raw in reader.messages(connections=[by_topic[TRACKS]])]
    assert len(answers) == 30 and originals == [m[5] for m in before if m[0] == TRACKS]
    assert answers[-1].model_id == predictor.model_id
    assert any(p.probability > 0 for a in answers for p in a.pedestrians)


def test_polygon_shapes_and_a_tf_ego_decode_like_boxes_and_odometry(tmp_path, predictor, demo):
    frames, lane_map = demo
    frames = frames[:25]
    log, _bag, osm = same_scene(tmp_path, frames, lane_map)
    expected = annotate_file(log, tmp_path / "v1.mcap", predictor=predictor)
    # the ego as /tf transforms map -> base_link, the tracks with polygon footprints every other frame
    from tests.runtime.ros2.helpers import odometry_dict, ros2_ids

    tf = []
    for fr in ros2_ids(frames):
        o = odometry_dict(fr)
        tf.append(
            (
                "/tf",
                types.TF_MESSAGE,
                types.msgdef(types.TF_MESSAGE),
                {
                    "transforms": [
                        {
                            "header": o["header"],
                            "child_frame_id": "base_link",
                            "transform": {
                                "translation": o["pose"]["pose"]["position"],
                                "rotation": o["pose"]["pose"]["orientation"],
                            },
                        }
                    ]
                },
                fr.timestamp_ns - 1,
            )
        )
    bag = write_bag(tmp_path / "tf.mcap", ros2_ids(frames), footprint_every=2, extra=tf)
    opts = AnnotateOptions(ros2=Ros2Options(map_file=str(osm), ego_topic="/tf"))
    got = annotate_file(bag, tmp_path / "tf_out.mcap", opts, predictor=predictor)
    assert got.frames == expected.frames == 25 and got.predictions == expected.predictions > 0
    want = v1_predictions(tmp_path / "v1.mcap", TOPIC_CROSSING)
    have = ros2_predictions(tmp_path / "tf_out.mcap")
    for stamp, probs in want.items():
        assert have[stamp] == pytest.approx(probs, abs=1e-5)


def _truncate_one_tracks_message(src: Path, dst: Path, index: int) -> None:
    """Copy a bag with the index-th tracks message cut to half its bytes."""
    from mcap.writer import Writer

    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        w = Writer(g)
        w.start(profile="ros2", library="test")
        ids: dict[int, int] = {}
        schemas: dict[int, int] = {}
        k = 0
        for s, c, m in reader.iter_messages(log_time_order=False):
            if s.id not in schemas:
                schemas[s.id] = w.register_schema(s.name, s.encoding, s.data)
            if c.id not in ids:
                ids[c.id] = w.register_channel(c.topic, c.message_encoding, schemas[s.id])
            data = m.data
            if c.topic == TRACKS:
                if k == index:
                    data = data[: len(data) // 2]
                k += 1
            w.add_message(ids[c.id], m.log_time, data, m.publish_time, m.sequence)
        w.finish()


def test_truncated_cdr_fails_the_bag_naming_the_record_or_is_skipped(tmp_path, predictor, demo):
    frames, lane_map = demo
    _log, bag, osm = same_scene(tmp_path, frames[:12], lane_map)
    bad = tmp_path / "bad.mcap"
    _truncate_one_tracks_message(bag, bad, 5)
    opts = AnnotateOptions(ros2=Ros2Options(map_file=str(osm)))
    with pytest.raises(GraphsimInputError, match=rf"message 12 on '{TRACKS}'.*truncated CDR in object \d+"):
        annotate_file(bad, tmp_path / "out.mcap", opts, predictor=predictor)
    assert not (tmp_path / "out.mcap").exists() and not (tmp_path / "out.mcap.partial").exists()
    skip = AnnotateOptions(ros2=opts.ros2, bad_frames=BadFramePolicy.SKIP)
    summary = annotate_file(bad, tmp_path / "out.mcap", skip, predictor=predictor)
    assert summary.frames == 11 and summary.dropped == {"malformed": 1}
    assert len(_raw_messages(tmp_path / "out.mcap")) == 24 + 11  # every input record kept


def test_unknown_type_on_the_tracks_topic_is_refused_naming_topic_and_type(tmp_path, predictor, demo):
    frames, lane_map = demo
    _log, _bag, osm = same_scene(tmp_path, frames[:3], lane_map)
    header = {"header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "map"}}
    extra = [(TRACKS, "std_msgs/msg/Header", types.msgdef("std_msgs/msg/Header"), header["header"], 1)]
    from mcap_ros2.writer import Writer

    bag = tmp_path / "unknown.mcap"
    with open(bag, "wb") as f:
        w = Writer(f)
        for topic, datatype, msgdef, message, t in extra:
            w.write_message(topic, w.register_msgdef(datatype, msgdef), message, log_time=t)
        w.finish()
    opts = AnnotateOptions(ros2=Ros2Options(map_file=str(osm)))
    with pytest.raises(GraphsimInputError, match=rf"channel '{TRACKS}' has type 'std_msgs/msg/Header'"):
        annotate_file(bag, tmp_path / "out.mcap", opts, predictor=predictor)
    assert not list(tmp_path.glob("out.mcap*"))


def test_a_bag_with_another_tracked_objects_definition_decodes_by_its_own_schema(tmp_path, predictor, demo):
    """A definition with an extra field (another Autoware release) takes the generic decoder."""
    from mcap_ros2.writer import Writer

    from tests.runtime.ros2.helpers import odometry_dict, ros2_ids, tracked_objects_dict

    frames, lane_map = demo
    frames = ros2_ids(frames[:15])
    log, _bag, osm = same_scene(tmp_path, frames, lane_map)
    text = types.msgdef(types.TRACKED_OBJECTS).replace(
        "float32 existence_probability", "float32 existence_probability\nuint16 lane_hint", 1
    )
    bag = tmp_path / "other.mcap"
    with open(bag, "wb") as f:
        w = Writer(f)
        tracks = w.register_msgdef(types.TRACKED_OBJECTS, text)
        odom = w.register_msgdef(types.ODOMETRY, types.msgdef(types.ODOMETRY))
        for fr in frames:
            msg = tracked_objects_dict(fr)
            for o in msg["objects"]:
                o["lane_hint"] = 7
            w.write_message(ODOM, odom, odometry_dict(fr), log_time=fr.timestamp_ns)
            w.write_message(TRACKS, tracks, msg, log_time=fr.timestamp_ns)
        w.finish()
    got = annotate_file(
        bag, tmp_path / "o.mcap", AnnotateOptions(ros2=Ros2Options(map_file=str(osm))), predictor=predictor
    )
    want = annotate_file(log, tmp_path / "v.mcap", predictor=predictor)
    assert got.predictions == want.predictions > 0
    have = ros2_predictions(tmp_path / "o.mcap")
    for stamp, probs in v1_predictions(tmp_path / "v.mcap", TOPIC_CROSSING).items():
        assert have[stamp] == pytest.approx(probs, abs=1e-5)


def test_missing_ego_and_missing_map_are_clear_errors(tmp_path, predictor, demo):
    frames, lane_map = demo
    _log, bag, osm = same_scene(tmp_path, frames[:3], lane_map)
    with pytest.raises(GraphsimInputError, match="needs the Lanelet2 map"):
        annotate_file(bag, tmp_path / "o.mcap", predictor=predictor)
    opts = AnnotateOptions(ros2=Ros2Options(map_file=str(osm), ego_topic="/nope"))
    with pytest.raises(GraphsimInputError, match="no ego pose on '/nope' before this tracks frame"):
        annotate_file(bag, tmp_path / "o.mcap", opts, predictor=predictor)
    empty = tmp_path / "empty.osm"
    empty.write_text(
        '<?xml version="1.0"?><osm version="0.6">'
        '<node id="1" lat="0" lon="0"><tag k="local_x" v="1"/><tag k="local_y" v="2"/></node></osm>'
    )
    with pytest.raises(GraphsimInputError, match=r"empty.osm: no vehicle lanelet"):
        annotate_file(
            bag, tmp_path / "o.mcap", AnnotateOptions(ros2=Ros2Options(map_file=str(empty))), predictor=predictor
        )
    assert not list(tmp_path.glob("o.mcap*"))


def test_cli_annotates_a_bag_with_map_and_foxglove(tmp_path, demo, capsys):
    frames, lane_map = demo
    _log, bag, osm = same_scene(tmp_path, frames[:8], lane_map)
    out = tmp_path / "cli.mcap"
    rc = main(["annotate", str(bag), "--map", str(osm), "-o", str(out), "--foxglove", "--no-progress", "--json"])
    assert rc == 0, capsys.readouterr().err
    topics = {m[0] for m in _raw_messages(out)}
    assert {TOPIC_ROS2_CROSSING, "/graphsim/scene", "/graphsim/scene_map", TRACKS, ODOM} == topics
    rc = main(["annotate", str(bag), "-o", str(tmp_path / "x.mcap"), "--no-progress"])
    assert rc == 1 and "needs the Lanelet2 map (--map MAP.osm)" in capsys.readouterr().err


def test_provenance_records_the_map_by_content_not_by_path(tmp_path, demo):
    import hashlib
    import shutil
    from dataclasses import replace

    from graphsim.runtime.apps.annotate_options import LogStatus
    from graphsim.runtime.apps.annotate_pool import annotate_many
    from graphsim.runtime.apps.provenance import read_provenance

    frames, lane_map = demo
    _log, bag, osm = same_scene(tmp_path, frames[:8], lane_map)
    out = tmp_path / "annotated.mcap"
    options = AnnotateOptions(ros2=Ros2Options(map_file=str(osm)))

    def rerun(opts: AnnotateOptions) -> tuple[LogStatus, str]:
        summary, failures = annotate_many([bag], out, opts, workers=1, show_progress=False)
        assert failures == []
        return summary.logs[0].status, summary.logs[0].detail

    assert rerun(options) == (LogStatus.DONE, "no output")
    record = read_provenance(out)
    assert record is not None and record.map_sha256 == hashlib.sha256(osm.read_bytes()).hexdigest()
    assert rerun(options) == (LogStatus.SKIPPED, "")
    moved = tmp_path / "elsewhere" / "renamed.osm"
    moved.parent.mkdir()
    shutil.copy(osm, moved)
    assert rerun(replace(options, ros2=replace(options.ros2, map_file=str(moved)))) == (LogStatus.SKIPPED, "")
    # the same path, other bytes (a comment: the same lanes, yet another file)
    osm.write_text(osm.read_text().replace("</osm>", "<!-- edited --></osm>"))
    assert rerun(options) == (LogStatus.DONE, "output was made with another map")
    assert read_provenance(out).map_sha256 == hashlib.sha256(osm.read_bytes()).hexdigest()
    assert rerun(options) == (LogStatus.SKIPPED, "")
