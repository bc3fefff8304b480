"""graphsim annotate on ROS 2 bags: Autoware tracks in, graphsim_msgs/CrossingPredictions out."""

import math
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from graphsim.runtime.annotate import AnnotateOptions, BadFramePolicy, annotate_file
from graphsim.runtime.cli import main
from graphsim.runtime.errors import GraphsimInputError
from graphsim.runtime.logio import TOPIC_CROSSING, iter_log, iter_tracks, read_map
from graphsim.runtime.predictor import Predictor
from graphsim.runtime.ros2 import types
from graphsim.runtime.ros2.options import TOPIC_GRAPHSIM_V1_CROSSING, TOPIC_ROS2_CROSSING, Ros2Options
from tests.runtime.ros2_helpers import ODOM, TRACKS, same_scene, write_bag

DEMO = Path(__file__).resolve().parents[2] / "runtime" / "data" / "demo.mcap"


@pytest.fixture(scope="module")
def predictor():
    return Predictor()


@pytest.fixture(scope="module")
def demo():
    return list(iter_tracks(DEMO))[:80], read_map(DEMO)


def ros2_predictions(path: Path) -> dict[int, dict[str, float]]:
    """{stamp_ns: {uuid hex: probability}} of the CrossingPredictions, decoded from the embedded schema."""
    out = {}
    with open(path, "rb") as f:
        for schema, channel, _message, decoded in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
            topics=[TOPIC_ROS2_CROSSING]
        ):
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
