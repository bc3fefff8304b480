"""Writes a tiny, format-exact nuScenes v1.0 release (all 13 tables) plus a map expansion 1.3 file.

Motion is analytic so tests can compare the converter against closed forms:

* the ego's rear-axle pose moves along +x at ``EGO_SPEED`` m/s while its yaw turns at
  ``EGO_YAW_RATE``, sampled at every sample_data timestamp (keyframes and sweeps);
* ``ped-circle`` walks counter-clockwise on a circle of radius ``CIRCLE_R`` around
  ``CIRCLE_C`` at ``CIRCLE_W`` rad/s, heading along the tangent;
* ``car-gap`` drives along y = 10 at 8 m/s, annotated in keyframes 0, 1, 3, 4 (a gap at 2);
* ``ped-cross`` crosses the road (+y) at x = ``CROSS_X`` inside the crosswalk, ahead of the ego;
* ``ped-behind`` crosses at x = -15, behind the ego;
* ``barrier`` is static clutter.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

VERSION = "v1.0-test"
LOCATION = "test-town"
T0_US = 1_533_151_603_547_590
KEY_DT_US = [500_000, 499_000, 501_000, 500_500]  # keyframes are only roughly 0.5 s apart
EGO_SPEED = 5.0
EGO_YAW_RATE = 0.02  # rad/s: the pose turns slowly while it slides along +x (so slerp is exercised)
CIRCLE_R = 10.0
CIRCLE_C = (30.0, 20.0)
CIRCLE_W = 0.15
CROSS_X = 30.0
LANE_WIDTH = 4.0


def key_times_us() -> list[int]:
    times = [T0_US]
    for dt in KEY_DT_US:
        times.append(times[-1] + dt)
    return times


def quat_yaw(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def ego_xy(t_s: float) -> tuple[float, float]:
    return EGO_SPEED * t_s, 0.0


def circle_pose(t_s: float) -> tuple[float, float, float]:
    a = CIRCLE_W * t_s
    return CIRCLE_C[0] + CIRCLE_R * math.cos(a), CIRCLE_C[1] + CIRCLE_R * math.sin(a), a + math.pi / 2


def _tok(name: str) -> str:
    return (name.encode().hex() + "0" * 32)[:32]


def _write(root: Path, name: str, records: list) -> None:
    (root / f"{name}.json").write_text(json.dumps(records, indent=0))


def write_release(dataroot: Path, *, drop_table: str | None = None) -> dict:
    """Write the release under ``dataroot``; returns handy tokens and paths."""
    root = dataroot / VERSION
    root.mkdir(parents=True, exist_ok=True)
    keys = key_times_us()
    scene_tok, log_tok = _tok("scene"), _tok("log")
    sensor = [{"token": _tok("sensor"), "channel": "LIDAR_TOP", "modality": "lidar"}]
    calib = [
        {
            "token": _tok("calib"),
            "sensor_token": _tok("sensor"),
            "translation": [0.94, 0.0, 1.84],
            "rotation": [0.707, -0.0, -0.0, -0.707],
            "camera_intrinsic": [],
        }
    ]
    samples = []
    for k, t in enumerate(keys):
        samples.append(
            {
                "token": _tok(f"sample{k}"),
                "timestamp": t,
                "prev": _tok(f"sample{k - 1}") if k else "",
                "next": _tok(f"sample{k + 1}") if k + 1 < len(keys) else "",
                "scene_token": scene_tok,
            }
        )
    # sample_data: the keyframe sweep at each sample plus one sweep half-way between samples
    sd_times = []
    for k, t in enumerate(keys):
        sd_times.append((t, k, True))
        if k + 1 < len(keys):
            sd_times.append(((t + keys[k + 1]) // 2, k, False))
    sample_data, ego_pose = [], []
    for i, (t, k, key) in enumerate(sd_times):
        x, y = ego_xy((t - T0_US) / 1e6)
        yaw = EGO_YAW_RATE * (t - T0_US) / 1e6
        ego_pose.append(
            {"token": _tok(f"pose{i}"), "timestamp": t, "rotation": quat_yaw(yaw), "translation": [x, y, 0.0]}
        )
        sample_data.append(
            {
                "token": _tok(f"sd{i}"),
                "sample_token": _tok(f"sample{k}"),
                "ego_pose_token": _tok(f"pose{i}"),
                "calibrated_sensor_token": _tok("calib"),
                "timestamp": t,
                "fileformat": "pcd",
                "is_key_frame": key,
                "height": 0,
                "width": 0,
                "filename": f"{'samples' if key else 'sweeps'}/LIDAR_TOP/{i}.pcd.bin",
                "prev": _tok(f"sd{i - 1}") if i else "",
                "next": _tok(f"sd{i + 1}") if i + 1 < len(sd_times) else "",
            }
        )
    categories = [
        ("human.pedestrian.adult", "Adult subcategory."),
        ("vehicle.car", "Vehicle designed primarily for personal use."),
        ("movable_object.barrier", "Temporary road barrier."),
    ]
    category = [{"token": _tok(n), "name": n, "description": d} for n, d in categories]
    attribute = [{"token": _tok("moving"), "name": "pedestrian.moving", "description": "moving"}]
    visibility = [
        {"token": "4", "level": "v80-100", "description": "visibility of whole object is between 80 and 100%"}
    ]

    def poses(kind: str, t_s: float) -> tuple[list[float], float, list[float]]:
        if kind == "ped-circle":
            x, y, yaw = circle_pose(t_s)
            return [x, y, 1.0], yaw, [0.6, 0.7, 1.8]
        if kind == "car-gap":
            return [-10.0 + 8.0 * t_s, 10.0, 0.8], 0.0, [1.9, 4.5, 1.6]
        if kind == "ped-cross":
            return [CROSS_X, -6.0 + 6.0 * t_s, 1.0], math.pi / 2, [0.6, 0.7, 1.8]
        if kind == "ped-behind":
            return [-15.0, -6.0 + 6.0 * t_s, 1.0], math.pi / 2, [0.6, 0.7, 1.8]
        return [20.0, -7.0, 0.5], 0.3, [2.0, 0.5, 1.0]

    objects = {
        "ped-circle": ("human.pedestrian.adult", [0, 1, 2, 3, 4]),
        "car-gap": ("vehicle.car", [0, 1, 3, 4]),
        "ped-cross": ("human.pedestrian.adult", [0, 1, 2, 3, 4]),
        "ped-behind": ("human.pedestrian.adult", [0, 1, 2, 3, 4]),
        "barrier": ("movable_object.barrier", [0, 1, 2, 3, 4]),
    }
    instance, annotations = [], []
    for name, (cat, ks) in objects.items():
        toks = [_tok(f"{name}-ann{k}") for k in ks]
        instance.append(
            {
                "token": _tok(name),
                "category_token": _tok(cat),
                "nbr_annotations": len(ks),
                "first_annotation_token": toks[0],
                "last_annotation_token": toks[-1],
            }
        )
        for j, k in enumerate(ks):
            translation, yaw, size = poses(name, (keys[k] - T0_US) / 1e6)
            annotations.append(
                {
                    "token": toks[j],
                    "sample_token": _tok(f"sample{k}"),
                    "instance_token": _tok(name),
                    "visibility_token": "4",
                    "attribute_tokens": [_tok("moving")] if "ped" in name else [],
                    "translation": translation,
                    "size": size,
                    "rotation": quat_yaw(yaw),
                    "prev": toks[j - 1] if j else "",
                    "next": toks[j + 1] if j + 1 < len(toks) else "",
                    "num_lidar_pts": 12,
                    "num_radar_pts": 0,
                }
            )
    tables = {
        "attribute": attribute,
        "calibrated_sensor": calib,
        "category": category,
        "ego_pose": ego_pose,
        "instance": instance,
        "log": [
            {
                "token": log_tok,
                "logfile": "n015-2018-08-01-16-32-59+0800",
                "vehicle": "n015",
                "date_captured": "2018-08-01",
                "location": LOCATION,
            }
        ],
        "map": [
            {
                "token": _tok("map"),
                "log_tokens": [log_tok],
                "category": "semantic_prior",
                "filename": "maps/test.png",
            }
        ],
        "sample": samples,
        "sample_annotation": annotations,
        "sample_data": sample_data,
        "scene": [
            {
                "token": scene_tok,
                "log_token": log_tok,
                "nbr_samples": len(keys),
                "first_sample_token": samples[0]["token"],
                "last_sample_token": samples[-1]["token"],
                "name": "scene-0001",
                "description": "analytic test scene",
            }
        ],
        "sensor": sensor,
        "visibility": visibility,
    }
    for name, records in tables.items():
        if name != drop_table:
            _write(root, name, records)
    map_path = write_map_expansion(dataroot / "maps" / "expansion" / f"{LOCATION}.json")
    return {"root": root, "map": map_path, "tok": _tok, "keys_us": keys}


def write_map_expansion(path: Path) -> Path:
    """A straight two-way road along x (y in [-8, 8]), a crosswalk at x = CROSS_X, a left-turn connector."""
    path.parent.mkdir(parents=True, exist_ok=True)
    nodes: list[dict] = []
    polygons: list[dict] = []

    def polygon(token: str, ring: list[tuple[float, float]]) -> str:
        toks = []
        for i, (x, y) in enumerate(ring):
            nt = f"{token}-n{i}"
            nodes.append({"token": nt, "x": x, "y": y})
            toks.append(nt)
        polygons.append({"token": token, "exterior_node_tokens": toks, "holes": []})
        return token

    half = LANE_WIDTH / 2
    polygon("poly-drivable", [(-60.0, -8.0), (120.0, -8.0), (120.0, 8.0), (-60.0, 8.0)])
    polygon("poly-cross", [(CROSS_X - 2, -8.0), (CROSS_X + 2, -8.0), (CROSS_X + 2, 8.0), (CROSS_X - 2, 8.0)])
    polygon("poly-lane-east", [(-60.0, -half), (120.0, -half), (120.0, half), (-60.0, half)])
    polygon("poly-lane-west", [(120.0, half), (-60.0, half), (-60.0, 3 * half), (120.0, 3 * half)])
    polygon("poly-walk", [(-60.0, 8.0), (120.0, 8.0), (120.0, 11.0), (-60.0, 11.0)])
    lane = {
        "lane_type": "CAR",
        "from_edge_line_token": None,
        "to_edge_line_token": None,
        "left_lane_divider_segments": [],
        "right_lane_divider_segments": [],
    }
    data = {
        "version": "1.3",
        "polygon": polygons,
        "line": [],
        "node": nodes,
        "drivable_area": [{"token": "drivable-1", "polygon_tokens": ["poly-drivable"]}],
        "road_segment": [],
        "road_block": [],
        "lane": [
            {"token": "lane-east", "polygon_token": "poly-lane-east", **lane},
            {"token": "lane-west", "polygon_token": "poly-lane-west", **lane},
        ],
        "ped_crossing": [{"token": "cross-1", "polygon_token": "poly-cross", "road_segment_token": None}],
        "walkway": [{"token": "walk-1", "polygon_token": "poly-walk"}],
        "stop_line": [],
        "carpark_area": [],
        "road_divider": [],
        "lane_divider": [],
        "traffic_light": [],
        "canbus": [],
        "lane_connector": [{"token": "conn-1", "polygon_token": None}],
        "connectivity": {
            "lane-east": {"incoming": [], "outgoing": ["conn-1"]},
            "conn-1": {"incoming": ["lane-east"], "outgoing": ["lane-far"]},
            "lane-west": {"incoming": [], "outgoing": []},
        },
        "arcline_path_3": {
            # two arcline records: 100 m then 80 m straight east along y = 0
            "lane-east": [
                {
                    "start_pose": [-60.0, 0.0, 0.0],
                    "end_pose": [40.0, 0.0, 0.0],
                    "shape": "SSS",
                    "radius": 999.0,
                    "segment_length": [50.0, 30.0, 20.0],
                },
                {
                    "start_pose": [40.0, 0.0, 0.0],
                    "end_pose": [120.0, 0.0, 0.0],
                    "shape": "SSS",
                    "radius": 999.0,
                    "segment_length": [80.0, 0.0, 0.0],
                },
            ],
            "lane-west": [
                {
                    "start_pose": [120.0, 2 * half, math.pi],
                    "end_pose": [-60.0, 2 * half, math.pi],
                    "shape": "SSS",
                    "radius": 999.0,
                    "segment_length": [180.0, 0.0, 0.0],
                },
            ],
            # quarter left turn of radius 10 from the end of lane-east
            "conn-1": [
                {
                    "start_pose": [120.0, 0.0, 0.0],
                    "end_pose": [130.0, 10.0, math.pi / 2],
                    "shape": "LSS",
                    "radius": 10.0,
                    "segment_length": [math.pi * 5.0, 0.0, 0.0],
                },
            ],
        },
    }
    path.write_text(json.dumps(data))
    return path


def frame_times_s(factor: int = 5) -> np.ndarray:
    keys = np.array(key_times_us(), dtype=np.int64) * 1000
    inner = keys[:-1, None] + (np.diff(keys)[:, None] * np.arange(factor)[None, :]) // factor
    return (np.concatenate([inner.reshape(-1), keys[-1:]]) - T0_US * 1000) / 1e9
