import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.mcap_log import (
    TOPIC_CROSSING,
    TOPIC_LABELS,
    TOPIC_MAP,
    TOPIC_TRACKS,
    LogWriter,
    iter_log,
    iter_tracks,
    partial_path,
    read_labels,
    read_map,
)
from graphsim.runtime.proto import pb
from tests.runtime.helpers import frame, obj, straight_lane_map


def _write_log(path, frames=20):
    with LogWriter(path) as w:
        w.write_map(straight_lane_map(), 0)
        for i in range(frames):
            w.write_tracks(frame(i * 100_000_000, (i * 1.0, 0.0), [obj("p1", pb.PEDESTRIAN, 10.0, 3.0 - i * 0.1)]))
        w.write_predictions(
            pb.CrossingPredictions(
                timestamp_ns=0, model_id="m", pedestrians=[pb.PedestrianPrediction(track_id="p1", probability=0.7)]
            )
        )
        w.write_labels(
            pb.CrossingLabels(pedestrians=[pb.PedestrianLabel(track_id="p1", crossing=True, crossing_start_ns=5)]),
            (frames - 1) * 100_000_000,
        )


def test_round_trip(tmp_path):
    path = tmp_path / "log.mcap"
    _write_log(path)
    assert not partial_path(path).exists()
    tracks = list(iter_tracks(path))
    assert len(tracks) == 20
    assert tracks[3].objects[0].y == pytest.approx(2.7)
    assert tracks[3].timestamp_ns == 300_000_000
    assert read_map(path) == straight_lane_map()
    assert read_labels(path).pedestrians[0].crossing_start_ns == 5
    topics = [m.topic for m in iter_log(path)]
    assert topics.count(TOPIC_MAP) == 1
    assert topics.count(TOPIC_LABELS) == 1
    assert topics.count(TOPIC_CROSSING) == 1


def test_mcap_library_decodes_without_our_generated_code(tmp_path):
    path = tmp_path / "log.mcap"
    _write_log(path)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = list(reader.iter_decoded_messages())
    by_topic = {}
    for schema, channel, _, message in decoded:
        by_topic.setdefault(channel.topic, []).append((schema.name, message))
    assert by_topic[TOPIC_TRACKS][0][0] == "graphsim.v1.TrackedObjects"
    # the decoder builds its own classes from the embedded FileDescriptorSet
    first = by_topic[TOPIC_TRACKS][5][1]
    assert type(first) is not pb.TrackedObjects
    assert first.objects[0].track_id == "p1"
    assert first.ego.x == pytest.approx(5.0)
    assert by_topic[TOPIC_MAP][0][1].lanes[0].id == "east"


def test_failed_writer_leaves_no_output(tmp_path):
    path = tmp_path / "log.mcap"
    with pytest.raises(RuntimeError), LogWriter(path) as w:
        w.write_map(straight_lane_map(), 0)
        raise RuntimeError("simulated failure")
    assert not path.exists()
    assert not partial_path(path).exists()


def test_truncated_log_raises_naming_the_file(tmp_path):
    path = tmp_path / "log.mcap"
    _write_log(path, frames=300)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(GraphsimInputError, match=r"cut\.mcap"):
        list(iter_tracks(cut))


def test_a_corrupt_compressed_chunk_raises_naming_the_file(tmp_path):
    path = tmp_path / "log.mcap"
    _write_log(path, frames=300)
    data = bytearray(path.read_bytes())
    with open(path, "rb") as f:
        chunk = next(c for c in make_reader(f).get_summary().chunk_indexes if c.compression)
    # The chunk record: opcode, length, start/end times, uncompressed size and CRC, the compression
    # name, the records' length, then the compressed frame, whose magic number is broken here.
    frame_at = chunk.chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4 + 4 + len(chunk.compression) + 8
    data[frame_at : frame_at + 4] = bytes(b ^ 0xFF for b in data[frame_at : frame_at + 4])
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    # zstd's own error type, which no reader error tuple named: wrapped like any other.
    with pytest.raises(GraphsimInputError, match=r"bad\.mcap: corrupt or truncated mcap after \d+ messages"):
        list(iter_tracks(bad))


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(GraphsimInputError, match=r"nope\.mcap"):
        list(iter_tracks(tmp_path / "nope.mcap"))


def test_same_input_gives_identical_bytes(tmp_path):
    _write_log(tmp_path / "a.mcap")
    _write_log(tmp_path / "b.mcap")
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()
