import json
import re

import numpy as np
import pytest

from graphsim.runtime.apps.cli import main
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.mcap_log import TOPIC_LABELS, TOPIC_MAP, TOPIC_TRACKS, iter_log, iter_tracks, read_labels
from graphsim.runtime.preprocessing.protocol import ProtocolConfig
from graphsim.runtime.preprocessing.tracks import Category, frame_from_proto
from graphsim.runtime.proto import pb
from graphsim.tools.convert.categories import ClutterPolicy
from graphsim.tools.convert.labelfile import read_label_file
from graphsim.tools.convert.nuscenes import NuScenesConfig, index_scenes, scene_tracks
from graphsim.tools.convert.nuscenes_map import MapConfig, lane_map_from_expansion, read_map_expansion
from graphsim.tools.convert.nuscenes_tables import load_tables
from graphsim.tools.convert.output import ConvertedLog, convert_all
from graphsim.tools.convert.pipeline import ConvertOutput, convert_nuscenes, label_log
from graphsim.tools.dataset.labeling import LabelConfig
from graphsim.tools.output_digest import folder_digest
from graphsim.train.data.config import Split
from tests.runtime.io.test_dataset_manifest import assert_trainer_reads_manifest

from . import nuscenes_fixture as fx

TOK = fx._tok


def _convert(src, out, *extra):
    return main(["convert", "nuscenes", str(src), "--out", str(out), "--no-progress", *extra])


def _outputs(out):
    return sorted(p.name for p in out.iterdir()) if out.exists() else []


def test_convert_nuscenes_end_to_end(tmp_path, capsys):
    fx.write_release(tmp_path / "src")
    out = tmp_path / "out"
    assert _convert(tmp_path / "src", out) == 0
    assert _outputs(out) == ["manifest.json", "scene-0001.mcap"]
    log = out / "scene-0001.mcap"
    topics = [m.topic for m in iter_log(log)]
    assert topics[0] == TOPIC_MAP and topics.count(TOPIC_MAP) == 1 and topics.count(TOPIC_LABELS) == 1
    frames = [frame_from_proto(m) for m in iter_tracks(log)]
    assert len(frames) == topics.count(TOPIC_TRACKS) == 21
    assert np.diff([f.timestamp_ns for f in frames]).min() > 0
    np.testing.assert_allclose(np.diff([f.timestamp_ns for f in frames]) / 1e6, 100.0, atol=0.5)  # 10 Hz
    cats = {tid: int(c) for tid, c in zip(frames[0].track_ids, frames[0].category, strict=True)}
    assert cats[TOK("barrier")] == Category.OTHER and cats[TOK("car-gap")] == Category.VEHICLE
    labels = {p.track_id: p for p in read_labels(log).pedestrians}
    # ped-behind never enters the front view: no label (as in the simulator)
    assert set(labels) == {TOK("ped-circle"), TOK("ped-cross")}
    assert labels[TOK("ped-cross")].crossing and labels[TOK("ped-cross")].derived
    assert not labels[TOK("ped-circle")].crossing
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["files"] == ["scene-0001.mcap"]
    assert manifest["splits"] == {"train": ["scene-0001.mcap"], "val": [], "test": []}
    assert manifest["split_unit"] == "log" and manifest["logs"][0]["split"] == "train"
    assert "--ignore-manifest" in manifest["notes"][0]  # a single log cannot be split by log: say so
    assert assert_trainer_reads_manifest(out) == {"scene-0001.mcap": Split.TRAIN}
    assert manifest["totals"]["frames"] == 21 and manifest["totals"]["crossing_pedestrians"] == 1
    assert manifest["logs"][0]["pedestrians"] == 3 and manifest["converter_version"] >= 1
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["logs"] == 1

    out2 = tmp_path / "out2"
    assert _convert(tmp_path / "src", out2, "--clutter", "drop") == 0
    ids = {o.track_id for m in iter_tracks(out2 / "scene-0001.mcap") for o in m.objects}
    assert TOK("barrier") not in ids and TOK("car-gap") in ids


def _edit(root, table, fn):
    path = root / fx.VERSION / f"{table}.json"
    records = json.loads(path.read_text())
    fn(records)
    path.write_text(json.dumps(records))


def _ann(records, token):
    return next(r for r in records if r["token"] == token)


@pytest.mark.parametrize(
    ("case", "match"),
    [
        ("missing_table", r"instance\.json: missing nuScenes table"),
        ("broken_link", r"sample_annotation\.json: record '.*': field 'next' refers to missing"),
        ("unknown_category", r"unknown category 'vehicle.hovercraft'"),
        ("timestamps", r"sample\.json: record '.*': field 'timestamp' .* out of order"),
        ("map", r"test-town\.json: unreadable map expansion"),
        ("bad_vector", r"sample_annotation\.json: record '.*': field 'rotation' must be 4 finite numbers"),
        ("missing_map", r"test-town\.json: map expansion file not found"),
        ("chain_loop", r"instance\.json: record '.*': sample_annotation chain loops at"),
        ("bad_prev", r"sample\.json: record '.*': field 'prev' is '.*', expected '.*'"),
    ],
)
def test_bad_input_fails_cleanly(tmp_path, capsys, case, match):
    src = tmp_path / "src"
    fx.write_release(src, drop_table="instance" if case == "missing_table" else None)
    if case == "broken_link":
        _edit(src, "sample_annotation", lambda r: _ann(r, TOK("car-gap-ann1")).update(next="deadbeef"))
    elif case == "unknown_category":
        _edit(src, "category", lambda r: r[1].update(name="vehicle.hovercraft"))
    elif case == "timestamps":
        _edit(src, "sample", lambda r: r[2].update(timestamp=r[1]["timestamp"] - 10))
    elif case == "bad_vector":
        _edit(src, "sample_annotation", lambda r: r[3].update(rotation=[1.0, 0.0, "x"]))
    elif case == "map":
        (src / "maps" / "expansion" / "test-town.json").write_text("{truncated")
    elif case == "chain_loop":
        _edit(src, "sample_annotation", lambda r: _ann(r, TOK("car-gap-ann1")).update(next=TOK("car-gap-ann0")))
    elif case == "bad_prev":
        _edit(src, "sample", lambda r: r[2].update(prev=r[0]["token"]))
    elif case == "missing_map":
        (src / "maps" / "expansion" / "test-town.json").unlink()
    out = tmp_path / "out"
    assert _convert(src, out) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert re.search(match, err), err
    assert [n for n in _outputs(out) if n.endswith((".mcap", ".json", ".partial"))] == []


def test_label_file_csv_and_json(tmp_path):
    src = tmp_path / "src"
    fx.write_release(src)
    csv = tmp_path / "labels.csv"
    csv.write_text(
        "instance_token,crossing,crossing_start_frame,crossing_end_frame\n"
        f"{TOK('ped-circle')},1,7,12\n{TOK('ped-cross')},0,,\n{TOK('not-in-scene')},1,3,4\n"
    )
    assert _convert(src, tmp_path / "a", "--labels", str(csv)) == 0
    log = tmp_path / "a" / "scene-0001.mcap"
    labels = {p.track_id: p for p in read_labels(log).pedestrians}
    times = [m.timestamp_ns for m in iter_tracks(log)]
    assert set(labels) == {TOK("ped-circle"), TOK("ped-cross")}  # only the listed pedestrians
    circle = labels[TOK("ped-circle")]
    assert circle.crossing and not circle.derived
    assert (circle.crossing_start_ns, circle.crossing_end_ns) == (times[7], times[12])
    assert not labels[TOK("ped-cross")].crossing and labels[TOK("ped-cross")].front_view_end_ns > 0
    # the front-view span comes from geometry, the crossing fields from the file
    assert labels[TOK("ped-circle")].front_view_start_ns > 0

    js = tmp_path / "labels.json"
    js.write_text(
        json.dumps({TOK("ped-behind"): {"crossing": True, "crossing_start_ns": times[3], "crossing_end_ns": None}})
    )
    assert _convert(src, tmp_path / "b", "--labels", str(js)) == 0
    (behind,) = read_labels(tmp_path / "b" / "scene-0001.mcap").pedestrians
    assert behind.crossing and behind.crossing_start_ns == times[3] and behind.crossing_end_ns == 0
    assert behind.front_view_start_ns == 0  # listed in the file though never in the front view

    not_records = tmp_path / "not_records.json"
    not_records.write_text(json.dumps({TOK("ped-cross"): True}))
    with pytest.raises(GraphsimInputError, match=r"not_records\.json: record '[^']+': not a JSON object"):
        read_label_file(not_records)

    bad = tmp_path / "bad.csv"
    bad.write_text(f"instance_token,crossing,crossing_start_frame,crossing_end_frame\n{TOK('ped-cross')},1,99,\n")
    assert _convert(src, tmp_path / "c", "--labels", str(bad)) == 2
    assert not (tmp_path / "c" / "manifest.json").exists() and not (tmp_path / "c" / "scene-0001.mcap").exists()


def test_bad_split_fails_before_writing(tmp_path, capsys):
    fx.write_release(tmp_path / "src")
    assert _convert(tmp_path / "src", tmp_path / "out", "--split", "0.5", "0.5", "0.5") == 2
    assert "sum to 1" in capsys.readouterr().err
    assert _outputs(tmp_path / "out") == []


def test_same_inputs_give_the_same_bytes_through_the_cli_the_library_and_overwrite(tmp_path):
    """Every output file (logs and manifest.json) has the same sha256 whichever way the same conversion runs."""
    src = tmp_path / "src"
    fx.write_release(src)
    args = ("--split", "0", "0.5", "0.5", "--clutter", "drop")
    assert _convert(src, tmp_path / "cli", *args) == 0
    assert _convert(src, tmp_path / "cli", *args, "--overwrite") == 0
    output = ConvertOutput(tmp_path / "lib", LabelConfig(), ProtocolConfig(), (0.0, 0.5, 0.5), progress=False)
    convert_nuscenes(src, NuScenesConfig(clutter=ClutterPolicy.DROP), output)
    digest = folder_digest(tmp_path / "cli")
    assert sorted(digest) == ["manifest.json", "scene-0001.mcap"]
    assert folder_digest(tmp_path / "lib") == digest
    # a different option is a different output: the digest sees it
    assert _convert(src, tmp_path / "other") == 0
    assert folder_digest(tmp_path / "other")["manifest.json"] != digest["manifest.json"]


def test_convert_output_checks_the_split_before_any_input_is_read(tmp_path):
    with pytest.raises(GraphsimInputError, match=r"split fractions \(0.5, 0.5, 0.5\) must be three shares"):
        ConvertOutput(tmp_path, LabelConfig(), ProtocolConfig(), (0.5, 0.5, 0.5))


def test_failed_run_removes_logs_it_wrote(tmp_path):
    info = fx.write_release(tmp_path / "src")
    tables = load_tables(info["root"])
    scene = next(iter(tables.tables["scene"].values()))
    tracks = scene_tracks(tables, scene, index_scenes(tables), NuScenesConfig())
    lane_map = lane_map_from_expansion(read_map_expansion(info["map"]), info["map"], "test-town", MapConfig())
    good = ConvertedLog(
        "good",
        "s",
        tracks,
        lane_map,
        pb.CrossingLabels(pedestrians=label_log(tracks, lane_map, LabelConfig())),
        "derived",
    )

    def one(item):
        if item == "bad":
            raise GraphsimInputError("bad record")
        return good

    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(GraphsimInputError):
        convert_all(["good", "bad"], one, out, ProtocolConfig(), {}, "t", progress=False)
    assert list(out.iterdir()) == []
