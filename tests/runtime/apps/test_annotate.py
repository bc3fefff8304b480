import hashlib
import json
from pathlib import Path

import pytest
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from graphsim.runtime.apps.annotate import annotate_file
from graphsim.runtime.apps.annotate_options import AnnotateOptions, BadFramePolicy
from graphsim.runtime.apps.annotate_pool import annotate_many, output_paths
from graphsim.runtime.apps.cli import main
from graphsim.runtime.apps.provenance import RECORD_NAME
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.inference.state import VehicleState
from graphsim.runtime.io.foxglove_scene import TOPIC_SCENE, TOPIC_SCENE_MAP
from graphsim.runtime.io.mcap_log import TOPIC_CROSSING, LogWriter, iter_log
from graphsim.runtime.proto import pb
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene


def write_log(path: Path, frames=20, seed=0, tracks_topic="/graphsim/tracks", extras=True):
    lane_map = grid_lane_map()
    scene = synthetic_scene(3, 8, frames, seed=seed)
    with LogWriter(path, chunk_size=4096) as w:
        w.write_map(lane_map, scene[0].timestamp_ns)
        if extras:
            raw = w.writer
            schema = raw.register_schema(name="note", encoding="jsonschema", data=b'{"type": "object"}')
            channel = raw.register_channel(topic="/notes", message_encoding="json", schema_id=schema)
            raw.add_attachment(create_time=5, log_time=6, name="calib.txt", media_type="text/plain", data=b"k=1")
            raw.add_metadata("vehicle", {"id": "car-7"})
        for i, msg in enumerate(scene):
            w.write(tracks_topic, msg, msg.timestamp_ns, publish_time_ns=msg.timestamp_ns + 7)
            if extras and i % 5 == 0:
                raw.add_message(
                    channel,
                    log_time=msg.timestamp_ns + 1,
                    data=b'{"i": %d}' % i,
                    publish_time=msg.timestamp_ns + 2,
                    sequence=100 + i,
                )
    return path


def raw_records(path: Path):
    with open(path, "rb") as f:
        schemas, channels, messages, attachments, metadata = {}, {}, [], [], []
        for r in StreamReader(f, validate_crcs=True).records:
            if isinstance(r, Schema):
                schemas[r.id] = r
            elif isinstance(r, Channel):
                channels[r.id] = r
            elif isinstance(r, Message):
                messages.append(r)
            elif isinstance(r, Attachment):
                attachments.append((r.name, r.media_type, r.create_time, r.log_time, r.data))
            elif isinstance(r, Metadata):
                metadata.append((r.name, dict(r.metadata)))
    return schemas, channels, messages, attachments, metadata


def keyed(schemas, channels, messages):
    out = []
    for m in messages:
        ch = channels[m.channel_id]
        sc = schemas.get(ch.schema_id)
        out.append(
            (
                ch.topic,
                ch.message_encoding,
                sc.name if sc else None,
                sc.data if sc else None,
                m.log_time,
                m.publish_time,
                m.sequence,
                m.data,
            )
        )
    return out


@pytest.fixture(scope="module")
def options(graphsim_model_path):
    return AnnotateOptions(model_path=str(graphsim_model_path))


def test_output_keeps_every_record_and_answers_every_tracks_frame(tmp_path, options):
    src = write_log(tmp_path / "in.mcap")
    dst = tmp_path / "out.mcap"
    ticks = []
    summary = annotate_file(src, dst, options, progress=ticks.append)
    assert ticks == [1] * 20  # the progress bar advances once per tracks frame
    s_in, c_in, m_in, a_in, md_in = raw_records(src)
    s_out, c_out, m_out, a_out, md_out = raw_records(dst)
    original = keyed(s_in, c_in, m_in)
    annotated = keyed(s_out, c_out, m_out)
    kept = [k for k in annotated if k[0] != TOPIC_CROSSING]
    assert kept == original  # same bytes, times, sequence, schema and order
    assert a_out == a_in and len(a_in) == 1
    assert md_out[:-1] == md_in and ("vehicle", {"id": "car-7"}) in md_in
    # ... and last, the record of what it was made from (a rerun checks it before skipping the log)
    name, record = md_out[-1]
    assert name == RECORD_NAME
    assert record["input_sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    assert record["model_sha256"] == hashlib.sha256(Path(options.model_path).read_bytes()).hexdigest()
    assert record["model_id"] == Predictor(options.model_path).model_id
    tracks = [k for k in original if k[0] == "/graphsim/tracks"]
    crossing = [k for k in annotated if k[0] == TOPIC_CROSSING]
    assert len(crossing) == len(tracks) == summary.frames == 20
    assert [(c[4], c[5]) for c in crossing] == [(t[4], t[5]) for t in tracks]
    assert crossing[0][2] == "graphsim.v1.CrossingPredictions"
    preds = [pb.CrossingPredictions.FromString(c[7]) for c in crossing]
    assert [p.timestamp_ns for p in preds] == [pb.TrackedObjects.FromString(t[7]).timestamp_ns for t in tracks]
    assert summary.predictions == sum(len(p.pedestrians) for p in preds) == 16 * 3
    assert summary.positives == sum(q.crossing for p in preds for q in p.pedestrians)
    assert summary.pedestrians == 3
    assert len(summary.timing) == 20
    assert not (tmp_path / "out.mcap.partial").exists()
    # The output is a valid graphsim log for the ordinary reader too.
    assert sum(1 for m in iter_log(dst, topics=[TOPIC_CROSSING])) == 20


def test_annotate_equals_the_predictor_run_directly(tmp_path, options):
    src = write_log(tmp_path / "in.mcap", frames=12, seed=4, extras=False)
    dst = annotate_file(src, tmp_path / "out.mcap", options).outputs[0]
    state = VehicleState(Predictor(options.model_path), grid_lane_map())
    want = [state.update(m.message) for m in iter_log(src, topics=["/graphsim/tracks"])]
    got = [m.message for m in iter_log(dst, topics=[TOPIC_CROSSING])]
    assert got == want


def test_foxglove_scene_draws_every_pedestrian(tmp_path, options):
    from dataclasses import replace

    src = write_log(tmp_path / "in.mcap", frames=8, extras=False)
    dst = tmp_path / "out.mcap"
    annotate_file(src, dst, replace(options, foxglove=True))
    schemas, channels, messages, _, _ = raw_records(dst)
    scene = [m for m in messages if channels[m.channel_id].topic == TOPIC_SCENE]
    map_scene = [m for m in messages if channels[m.channel_id].topic == TOPIC_SCENE_MAP]
    for m in (scene[0], map_scene[0]):
        assert schemas[channels[m.channel_id].schema_id].name == "foxglove.SceneUpdate"
    # The map once on its own topic (Foxglove restores the latest message per topic on a seek).
    (map_update,) = [SceneUpdate.FromString(m.data) for m in map_scene]
    assert map_update.entities[0].id == "graphsim-map" and len(map_update.entities[0].lines) > 0
    assert map_scene[0].log_time == scene[0].log_time
    peds = [SceneUpdate.FromString(m.data) for m in scene]
    assert [u.entities[0].id for u in peds] == ["graphsim-pedestrians"] * 8
    assert all(len(u.entities[0].cubes) == 3 for u in peds)
    # Red grows with probability; before a prediction the boxes are grey.
    assert peds[0].entities[0].cubes[0].color.r == pytest.approx(0.6)
    crossing = [
        pb.CrossingPredictions.FromString(m.data) for m in messages if channels[m.channel_id].topic == TOPIC_CROSSING
    ]
    p = {q.track_id: q.probability for q in crossing[-1].pedestrians}
    texts = [t.text for t in peds[-1].entities[0].texts]
    assert sorted(texts) == sorted(f"{tid} {prob:.2f}" for tid, prob in p.items())


def test_tracks_topic_option(tmp_path, options):
    from dataclasses import replace

    src = write_log(tmp_path / "in.mcap", frames=6, tracks_topic="/perception/objects", extras=False)
    with pytest.raises(GraphsimInputError, match="/graphsim/tracks"):
        annotate_file(src, tmp_path / "a.mcap", options)
    summary = annotate_file(src, tmp_path / "b.mcap", replace(options, tracks_topic="/perception/objects"))
    assert summary.frames == 6
    assert not (tmp_path / "a.mcap").exists() and not (tmp_path / "a.mcap.partial").exists()


def test_truncated_input_fails_and_leaves_no_output(tmp_path, options):
    src = write_log(tmp_path / "in.mcap", frames=40)
    data = src.read_bytes()
    for name, cut in (("half", len(data) // 2), ("no_footer", len(data) - 20)):
        bad = tmp_path / f"{name}.mcap"
        bad.write_bytes(data[:cut])
        dst = tmp_path / f"{name}-out.mcap"
        with pytest.raises(GraphsimInputError, match=rf"{name}\.mcap: corrupt or truncated"):
            annotate_file(bad, dst, options)
        assert not dst.exists() and not Path(str(dst) + ".partial").exists()


def test_corrupt_input_fails_and_leaves_no_output(tmp_path, options):
    src = write_log(tmp_path / "in.mcap", frames=40)
    data = bytearray(src.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 64] = bytes(64)
    bad = tmp_path / "corrupt.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(GraphsimInputError, match=r"corrupt\.mcap"):
        annotate_file(bad, tmp_path / "out.mcap", options)
    assert list(tmp_path.glob("out.mcap*")) == []


def test_log_without_map_is_refused(tmp_path, options):
    src = tmp_path / "nomap.mcap"
    with LogWriter(src) as w:
        for msg in synthetic_scene(1, 2, 3):
            w.write_tracks(msg)
    with pytest.raises(GraphsimInputError, match=r"nomap\.mcap.*LaneMap"):
        annotate_file(src, tmp_path / "out.mcap", options)


def test_log_with_an_empty_map_is_refused_naming_the_file(tmp_path, options):
    src = tmp_path / "emptymap.mcap"
    with LogWriter(src) as w:
        frames = synthetic_scene(1, 2, 3)
        w.write_map(pb.LaneMap(), frames[0].timestamp_ns)
        for msg in frames:
            w.write_tracks(msg)
    with pytest.raises(GraphsimInputError, match=r"emptymap\.mcap: LaneMap on '/graphsim/map'.*no lanes"):
        annotate_file(src, tmp_path / "out.mcap", options)
    assert list(tmp_path.glob("out.mcap*")) == []


def test_pedestrians_are_distinct_ids_even_across_track_eviction(tmp_path, options):
    """The predictor forgets ped-0 while it is away; the summary still counts it once."""
    src = tmp_path / "gap.mcap"
    frames = synthetic_scene(2, 4, 40)
    with LogWriter(src) as w:
        w.write_map(grid_lane_map(), frames[0].timestamp_ns)
        for i, msg in enumerate(frames):
            if 5 <= i < 30:  # ped-0 leaves for 2.5 s, longer than the default 2 s idle timeout
                keep = [o for o in msg.objects if o.track_id != "ped-0"]
                del msg.objects[:]
                msg.objects.extend(keep)
            w.write_tracks(msg)
    assert annotate_file(src, tmp_path / "out.mcap", options).pedestrians == 2


def test_bad_frame_fails_the_log_or_is_skipped_and_counted(tmp_path, options):
    from dataclasses import replace

    src = tmp_path / "dup.mcap"
    frames = synthetic_scene(2, 4, 8)
    with LogWriter(src) as w:
        w.write_map(grid_lane_map(), frames[0].timestamp_ns)
        for i, msg in enumerate(frames):
            w.write_tracks(msg)
            if i == 5:
                w.write_tracks(msg)  # duplicate timestamp
    with pytest.raises(GraphsimInputError, match=r"dup.mcap: message \d+ .*duplicate"):
        annotate_file(src, tmp_path / "fail.mcap", options)
    assert not (tmp_path / "fail.mcap").exists()
    summary = annotate_file(src, tmp_path / "skip.mcap", replace(options, bad_frames=BadFramePolicy.SKIP))
    assert summary.frames == 8 and summary.dropped == {"duplicate": 1}


def test_output_paths(tmp_path):
    a, b = tmp_path / "x" / "a.mcap", tmp_path / "y" / "a.mcap"
    assert output_paths([a], tmp_path / "o.mcap") == [tmp_path / "o.mcap"]
    (tmp_path / "dir").mkdir()
    assert output_paths([a], tmp_path / "dir") == [tmp_path / "dir" / "a.mcap"]
    with pytest.raises(GraphsimInputError, match="share a file name"):
        output_paths([a, b], tmp_path / "dir")
    a.parent.mkdir()
    with pytest.raises(GraphsimInputError, match="input itself"):
        output_paths([a], a.parent)


def test_pool_with_one_corrupt_input_completes_the_others(tmp_path, options, capsys):
    good = [write_log(tmp_path / f"log{i}.mcap", frames=10, seed=i, extras=False) for i in range(2)]
    bad = tmp_path / "broken.mcap"
    bad.write_bytes(good[0].read_bytes()[:-300])
    out = tmp_path / "out"
    code = main(
        [
            "annotate",
            str(good[0]),
            str(bad),
            str(good[1]),
            "-o",
            str(out),
            "--model",
            options.model_path,
            "--workers",
            "2",
            "--json",
            "--no-progress",
        ]
    )
    assert code == 1
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert report["frames"] == 20
    assert [f["input"] for f in report["failures"]] == [str(bad)]
    assert "broken.mcap" in captured.err
    assert sorted(p.name for p in out.iterdir()) == ["log0.mcap", "log1.mcap"]
    summary, failures = annotate_many(good, tmp_path / "again", options, workers=1, show_progress=False)
    assert failures == [] and summary.frames == 20


def test_an_unexpected_error_in_one_input_does_not_stop_the_others(tmp_path, options, monkeypatch):
    """A bug (not bad input) on one log: that log fails, no output is left, the others complete."""
    from graphsim.runtime.apps import annotate

    logs = [write_log(tmp_path / f"{name}.mcap", frames=6, extras=False) for name in ("a", "bug", "c")]
    real_answer = annotate._LogAnnotator._answer

    def answer(self, record):
        if self.path.name == "bug.mcap" and self.index > 3:
            raise RuntimeError("injected fault")
        real_answer(self, record)

    monkeypatch.setattr(annotate._LogAnnotator, "_answer", answer)
    summary, failures = annotate_many(logs, tmp_path / "out", options, workers=1, show_progress=False)
    assert [f.input for f in failures] == [str(logs[1])]
    assert "bug.mcap: internal error RuntimeError: injected fault" in failures[0].error
    assert summary.frames == 12
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["a.mcap", "c.mcap"]


def test_foxglove_colour_turns_at_the_model_threshold():
    from graphsim.runtime.io.foxglove_scene import probability_color

    yellow = probability_color(0.2, threshold=0.2)
    assert (yellow.r, yellow.g) == (1.0, 1.0)
    below, above = probability_color(0.19, threshold=0.2), probability_color(0.21, threshold=0.2)
    assert below.g == 1.0 and below.r < 1.0  # green side: not crossing
    assert above.r == 1.0 and above.g < 1.0  # red side: crossing
    assert probability_color(0.0, 0.2).r == 0.0 and probability_color(1.0, 0.2).g == 0.0
    assert probability_color(0.5) == probability_color(0.5, 0.5)


def test_a_rerun_skips_only_outputs_that_are_finished_and_current(tmp_path, options):
    from dataclasses import replace

    from graphsim.runtime.apps.annotate_options import LogStatus

    logs = [write_log(tmp_path / f"log{i}.mcap", frames=6, seed=i, extras=False) for i in range(4)]
    out = tmp_path / "out"

    def rerun(opts=options, resume=True):
        summary, failures = annotate_many(logs, out, opts, workers=1, show_progress=False, resume=resume)
        assert failures == []
        return [(o.status, o.detail) for o in summary.logs]

    assert rerun() == [(LogStatus.DONE, "no output")] * 4
    first = {p.name: p.read_bytes() for p in out.iterdir()}
    assert rerun() == [(LogStatus.SKIPPED, "")] * 4
    # Damage the outputs three ways: truncated, a foreign finished mcap, another input's output.
    (out / "log0.mcap").write_bytes(first["log0.mcap"][:-100])
    (out / "log1.mcap").write_bytes(logs[1].read_bytes())
    (out / "log2.mcap").write_bytes(first["log3.mcap"])
    assert rerun() == [
        (LogStatus.DONE, "output is not a finished annotated log"),
        (LogStatus.DONE, "output is not a finished annotated log"),
        (LogStatus.DONE, "output was made from another input"),
        (LogStatus.SKIPPED, ""),
    ]
    assert {p.name: p.read_bytes() for p in out.iterdir()} == first  # the same bytes again
    assert {s for s, _ in rerun(replace(options, foxglove=True))} == {LogStatus.DONE}
    assert {d for _, d in rerun()} == {"output was made with another options"}
    assert {s for s, _ in rerun(resume=False)} == {LogStatus.DONE}


@pytest.mark.parametrize(
    ("kwargs", "flag"),
    [
        ({"workers": 0}, "--workers"),
        ({"workers": 0, "engine": "ray"}, "--workers"),
        ({"engine": "ray", "cpus_per_task": 0}, "--cpus-per-task"),
    ],
    ids=["pool-0-workers", "ray-0-cpus", "ray-0-cpus-per-task"],
)
def test_zero_workers_or_cpus_are_refused_by_name_before_any_log_is_touched(tmp_path, options, kwargs, flag):
    from graphsim.runtime.apps.annotate_options import Engine

    log = write_log(tmp_path / "log.mcap", frames=4)
    if "engine" in kwargs:
        kwargs = {**kwargs, "engine": Engine(kwargs["engine"])}
    with pytest.raises(GraphsimInputError, match=flag):  # a Ray of 0 CPUs would wait forever
        annotate_many([log], tmp_path / "out", options, show_progress=False, **kwargs)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
