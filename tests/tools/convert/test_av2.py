import json
import math
import re
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from graphsim.runtime.apps.cli import main
from graphsim.runtime.io.mcap_log import iter_tracks, read_labels, read_map
from graphsim.runtime.proto import pb

pa = pytest.importorskip("pyarrow")
feather = pytest.importorskip("pyarrow.feather")

AV2_ROOT = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "av2"
LOG_ID = "adcf7d18-0510-35b0-a2fa-b4cea13a6d76"


def _convert(src, out, *extra):
    return main(["convert", "av2", str(src), "--out", str(out), "--no-progress", *extra])


def _rot(qw, qx, qy, qz):
    """Rotation matrix of a unit quaternion, written out independently of the converter."""
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    w, x, y, z = qw / n, qx / n, qy / n, qz / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@pytest.fixture(scope="module")
def real_log(tmp_path_factory):
    log_dir = AV2_ROOT / LOG_ID
    if not (log_dir / "annotations.feather").is_file():
        pytest.skip(f"real Argoverse 2 log not found under {AV2_ROOT}")
    out = tmp_path_factory.mktemp("av2out")
    assert _convert(log_dir, out) == 0
    return log_dir, out / f"{LOG_ID}.mcap", json.loads((out / "manifest.json").read_text())


def test_real_log_pedestrian_tracks_and_frames_match_the_feather(real_log):
    log_dir, mcap, manifest = real_log
    ann = feather.read_table(log_dir / "annotations.feather").to_pydict()
    ped_rows = Counter(u for u, c in zip(ann["track_uuid"], ann["category"], strict=True) if c == "PEDESTRIAN")
    frames = list(iter_tracks(mcap))
    assert len(frames) == len(set(ann["timestamp_ns"]))
    assert [f.timestamp_ns for f in frames] == sorted(set(ann["timestamp_ns"]))
    written = Counter(o.track_id for f in frames for o in f.objects if o.category == pb.PEDESTRIAN)
    assert written == ped_rows  # same pedestrian tracks, each in as many frames as it has rows
    assert manifest["logs"][0]["pedestrians"] == len(ped_rows)
    assert manifest["logs"][0]["frames"] == len(frames)
    # every annotation row becomes one object (clutter kept as OTHER by default)
    assert sum(len(f.objects) for f in frames) == len(ann["timestamp_ns"])
    labels = read_labels(mcap).pedestrians
    # labelled: the pedestrians that enter the ego's front view (as in the simulator)
    assert {p.track_id for p in labels} <= set(ped_rows)
    assert len(labels) == manifest["logs"][0]["labelled_pedestrians"] > 0
    assert all(p.front_view_start_ns > 0 and p.derived for p in labels)


def test_real_log_pedestrian_city_position_by_hand(real_log):
    log_dir, mcap, _ = real_log
    ann = feather.read_table(log_dir / "annotations.feather").to_pydict()
    poses = feather.read_table(log_dir / "city_SE3_egovehicle.feather").to_pydict()
    i = next(i for i, c in enumerate(ann["category"]) if c == "PEDESTRIAN")
    ts, uuid = ann["timestamp_ns"][i], ann["track_uuid"][i]
    j = poses["timestamp_ns"].index(ts)
    r_ego = _rot(poses["qw"][j], poses["qx"][j], poses["qy"][j], poses["qz"][j])
    t_ego = np.array([poses["tx_m"][j], poses["ty_m"][j], poses["tz_m"][j]])
    city = r_ego @ np.array([ann["tx_m"][i], ann["ty_m"][i], ann["tz_m"][i]]) + t_ego
    r_city = r_ego @ _rot(ann["qw"][i], ann["qx"][i], ann["qy"][i], ann["qz"][i])
    frame = next(f for f in iter_tracks(mcap) if f.timestamp_ns == ts)
    obj = next(o for o in frame.objects if o.track_id == uuid)
    np.testing.assert_allclose([obj.x, obj.y, obj.z], city, atol=1e-6)
    assert obj.yaw == pytest.approx(math.atan2(r_city[1, 0], r_city[0, 0]), abs=1e-9)
    assert (obj.length, obj.width) == pytest.approx((ann["length_m"][i], ann["width_m"][i]))
    # the ego box centre sits ahead of the rear-axle pose along the ego's heading
    ego_yaw = math.atan2(r_ego[1, 0], r_ego[0, 0])
    assert frame.ego.x == pytest.approx(t_ego[0] + 1.43 * math.cos(ego_yaw))


def test_real_log_map_counts(real_log):
    log_dir, mcap, manifest = real_log
    (map_file,) = (log_dir / "map").glob("log_map_archive_*.json")
    data = json.loads(map_file.read_text())
    lane_map = read_map(mcap)
    assert len(lane_map.lanes) == len(data["lane_segments"])
    assert len(lane_map.crosswalks) == len(data["pedestrian_crossings"])
    assert len(lane_map.drivable_areas) == len(data["drivable_areas"])
    assert manifest["logs"][0]["lanes"] == len(data["lane_segments"])
    lanes = {lane.id: lane for lane in lane_map.lanes}
    for key, seg in data["lane_segments"].items():
        lane = lanes[str(key)]
        start = (
            np.array([seg["left_lane_boundary"][0]["x"], seg["left_lane_boundary"][0]["y"]])
            + np.array([seg["right_lane_boundary"][0]["x"], seg["right_lane_boundary"][0]["y"]])
        ) / 2
        np.testing.assert_allclose([lane.centerline[0].x, lane.centerline[0].y], start, atol=1e-9)
        assert set(lane.successors) == {str(s) for s in seg["successors"] if str(s) in lanes}


# --- a small synthetic log, written by the test, for exact transforms and bad input ---------------


def _write_log(root: Path, *, ann_category="PEDESTRIAN", pose_times=None, ann_times=None, map_text=None) -> Path:
    log = root / "synthetic-log"
    (log / "map").mkdir(parents=True)
    t = [1_000_000_000, 1_100_000_000, 1_200_000_000]
    pose_times = pose_times or [t[0] - 7, *t, t[2] + 50_000_000]
    yaw = math.pi / 2  # ego faces +y: ego-frame +x is city +y
    n = len(pose_times)
    feather.write_feather(
        pa.table(
            {
                "timestamp_ns": pa.array(pose_times, pa.int64()),
                "qw": [math.cos(yaw / 2)] * n,
                "qx": [0.0] * n,
                "qy": [0.0] * n,
                "qz": [math.sin(yaw / 2)] * n,
                "tx_m": [100.0] * n,
                "ty_m": [float(i) for i in range(n)],
                "tz_m": [0.0] * n,
            }
        ),
        log / "city_SE3_egovehicle.feather",
    )
    ann_times = ann_times or t
    m = len(ann_times)
    feather.write_feather(
        pa.table(
            {
                "timestamp_ns": pa.array(ann_times, pa.int64()),
                "track_uuid": ["p1"] * m,
                "category": [ann_category] * m,
                "length_m": [0.5] * m,
                "width_m": [0.6] * m,
                "height_m": [1.7] * m,
                "qw": [1.0] * m,
                "qx": [0.0] * m,
                "qy": [0.0] * m,
                "qz": [0.0] * m,
                "tx_m": [10.0] * m,
                "ty_m": [2.0] * m,
                "tz_m": [0.0] * m,
                "num_interior_pts": [5] * m,
            }
        ),
        log / "annotations.feather",
    )
    pt = lambda x, y: {"x": x, "y": y, "z": 0.0}  # noqa: E731
    archive = {
        "lane_segments": {
            "7": {
                "id": 7,
                "is_intersection": False,
                "lane_type": "VEHICLE",
                "left_lane_boundary": [pt(98.0, 0.0), pt(98.0, 50.0)],
                "right_lane_boundary": [pt(102.0, 0.0), pt(102.0, 30.0), pt(102.0, 50.0)],
                "successors": [8, 99],
                "predecessors": [],
                "right_neighbor_id": None,
                "left_neighbor_id": None,
                "left_lane_mark_type": "NONE",
                "right_lane_mark_type": "NONE",
            },
            "8": {
                "id": 8,
                "is_intersection": False,
                "lane_type": "BIKE",
                "left_lane_boundary": [pt(98.0, 50.0), pt(98.0, 60.0)],
                "right_lane_boundary": [pt(102.0, 50.0), pt(102.0, 60.0)],
                "successors": [],
                "predecessors": [7],
                "right_neighbor_id": None,
                "left_neighbor_id": None,
                "left_lane_mark_type": "NONE",
                "right_lane_mark_type": "NONE",
            },
        },
        "drivable_areas": {"3": {"id": 3, "area_boundary": [pt(95, -5), pt(105, -5), pt(105, 70), pt(95, 70)]}},
        "pedestrian_crossings": {
            "5": {"id": 5, "edge1": [pt(95, 10), pt(105, 10)], "edge2": [pt(95, 14), pt(105, 14)]}
        },
    }
    (log / "map" / "log_map_archive_synthetic-log____PIT_city_1.json").write_text(map_text or json.dumps(archive))
    return log


def test_synthetic_log_exact_transform_and_map(tmp_path):
    log = _write_log(tmp_path / "src")
    out = tmp_path / "out"
    assert _convert(tmp_path / "src", out) == 0  # a folder of log folders
    frames = list(iter_tracks(out / "synthetic-log.mcap"))
    assert [f.timestamp_ns for f in frames] == [1_000_000_000, 1_100_000_000, 1_200_000_000]
    # pose k (ty = k, with one pose before the first frame): ego-frame (10, 2) -> city (100 - 2, k + 10)
    for k, f in enumerate(frames, start=1):
        (obj,) = f.objects
        assert (obj.x, obj.y) == pytest.approx((98.0, k + 10.0), abs=1e-9)
        assert obj.yaw == pytest.approx(math.pi / 2)
        assert f.frame_id == "PIT_city_1"
    lane_map = read_map(out / "synthetic-log.mcap")
    lanes = {lane.id: lane for lane in lane_map.lanes}
    line = [(p.x, p.y) for p in lanes["7"].centerline]
    assert (line[0], line[-1]) == (pytest.approx((100.0, 0.0)), pytest.approx((100.0, 50.0)))
    assert lanes["7"].width == pytest.approx(4.0)
    assert list(lanes["7"].successors) == ["8"] and list(lanes["8"].predecessors) == ["7"]
    assert [(p.x, p.y) for p in lane_map.crosswalks[0].points] == [(95, 10), (105, 10), (105, 14), (95, 14)]
    assert log.is_dir()


@pytest.mark.parametrize(
    ("case", "match"),
    [
        ("missing_pose_file", r"city_SE3_egovehicle\.feather: file not found"),
        ("no_pose", r"no ego pose at annotation timestamp 1100000001"),
        ("unknown_category", r"annotations\.feather: record 0: unknown category 'HOVERBOARD'"),
        ("ann_order", r"annotations\.feather: record 2: field 'timestamp_ns' .* out of order"),
        ("pose_order", r"city_SE3_egovehicle\.feather: record 2: .* out of order"),
        ("map", r"log_map_archive_synthetic-log____PIT_city_1\.json: unreadable map"),
        ("broken_feather", r"annotations\.feather: unreadable feather file"),
        ("text_column", r"city_SE3_egovehicle\.feather: field 'tx_m' must be numeric"),
    ],
)
def test_bad_input_fails_cleanly(tmp_path, capsys, case, match):
    t = [1_000_000_000, 1_100_000_000, 1_200_000_000]
    kwargs = {
        "no_pose": {"ann_times": [t[0], t[1] + 1, t[2]]},
        "unknown_category": {"ann_category": "HOVERBOARD"},
        "ann_order": {"ann_times": [t[0], t[2], t[1]]},
        "pose_order": {"pose_times": [t[0], t[2], t[1]]},
        "map": {"map_text": '{"lane_segments": '},
    }.get(case, {})
    log = _write_log(tmp_path / "src", **kwargs)
    if case == "missing_pose_file":
        (log / "city_SE3_egovehicle.feather").unlink()
    if case == "broken_feather":  # truncated mid-file, as by an interrupted copy
        ann = log / "annotations.feather"
        ann.write_bytes(ann.read_bytes()[:400])
    if case == "text_column":
        pose = feather.read_table(log / "city_SE3_egovehicle.feather")
        i = pose.column_names.index("tx_m")
        feather.write_feather(
            pose.set_column(i, "tx_m", pa.array([str(v) for v in pose.column(i).to_pylist()])),
            log / "city_SE3_egovehicle.feather",
        )
    out = tmp_path / "out"
    assert _convert(log, out) == 2
    err = capsys.readouterr().err
    assert re.search(match, err), err
    assert not out.exists() or list(out.iterdir()) == []


def test_an_existing_dataset_is_refused_unless_overwriting(tmp_path, capsys):
    _write_log(tmp_path / "src")
    out = tmp_path / "out"
    assert _convert(tmp_path / "src", out) == 0
    before = (out / "manifest.json").read_bytes()
    assert _convert(tmp_path / "src", out) == 2
    assert "already holds a dataset" in capsys.readouterr().err
    assert (out / "manifest.json").read_bytes() == before  # untouched
    # a failed --overwrite run leaves neither the old manifest nor logs behind (nothing looks complete)
    (tmp_path / "src" / "synthetic-log" / "city_SE3_egovehicle.feather").unlink()
    assert _convert(tmp_path / "src", out, "--overwrite") == 2
    assert list(out.iterdir()) == []
