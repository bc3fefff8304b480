"""ROS 2 bags for tests, written with mcap-ros2-support's writer (an encoder independent of graphsim's)."""

import math
from collections.abc import Iterable, Sequence
from pathlib import Path

from mcap_ros2.writer import Writer

from graphsim.runtime.io.mcap_log import LogWriter
from graphsim.runtime.proto import pb
from graphsim.runtime.ros2 import types
from graphsim.runtime.ros2.convert import LABEL_OF_CATEGORY, uuid_of_track
from graphsim.runtime.ros2.lanelet2 import read_lanelet2, write_lanelet2

TRACKS = "/perception/object_recognition/tracking/objects"
ODOM = "/localization/kinematic_state"

ZERO3 = {"x": 0.0, "y": 0.0, "z": 0.0}
COV = [0.0] * 36


def _stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nanosec": t_ns % 1_000_000_000}


def _pose(o: pb.TrackedObject) -> dict:
    return {
        "position": {"x": o.x, "y": o.y, "z": o.z},
        "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(o.yaw / 2), "w": math.cos(o.yaw / 2)},
    }


def _body_twist(o: pb.TrackedObject) -> dict:
    c, s = math.cos(o.yaw), math.sin(o.yaw)
    return {"linear": {"x": c * o.vx + s * o.vy, "y": -s * o.vx + c * o.vy, "z": 0.0}, "angular": ZERO3}


def tracked_objects_dict(frame: pb.TrackedObjects, footprint: bool = False) -> dict:
    objects = []
    for o in frame.objects:
        shape = {"type": 0, "footprint": {"points": []}, "dimensions": {"x": o.length, "y": o.width, "z": o.height}}
        if footprint:  # a polygon of the same extent
            hx, hy = o.length / 2, o.width / 2
            pts = [{"x": x, "y": y, "z": 0.0} for x, y in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))]
            shape = {"type": 2, "footprint": {"points": pts}, "dimensions": {"x": 0.0, "y": 0.0, "z": o.height}}
        objects.append(
            {
                "object_id": {"uuid": list(uuid_of_track(o.track_id))},
                "existence_probability": 0.9,
                "classification": [
                    {"label": 0, "probability": 0.1},
                    {"label": LABEL_OF_CATEGORY[o.category], "probability": 0.8},
                ],
                "kinematics": {
                    "pose_with_covariance": {"pose": _pose(o), "covariance": COV},
                    "orientation_availability": 2,
                    "twist_with_covariance": {"twist": _body_twist(o), "covariance": COV},
                    "acceleration_with_covariance": {
                        "accel": {"linear": ZERO3, "angular": ZERO3},
                        "covariance": COV,
                    },
                    "is_stationary": False,
                },
                "shape": shape,
            }
        )
    return {"header": {"stamp": _stamp(frame.timestamp_ns), "frame_id": "map"}, "objects": objects}


def odometry_dict(frame: pb.TrackedObjects) -> dict:
    e = frame.ego
    return {
        "header": {"stamp": _stamp(frame.timestamp_ns), "frame_id": "map"},
        "child_frame_id": "base_link",
        "pose": {"pose": _pose(e), "covariance": COV},
        "twist": {"twist": _body_twist(e), "covariance": COV},
    }


def write_bag(
    path: Path,
    frames: Sequence[pb.TrackedObjects],
    footprint_every: int = 0,
    extra: Iterable[tuple[str, str, str, dict, int]] = (),
    odometry: bool = True,
) -> Path:
    """An Autoware bag: per frame an Odometry (unless not ``odometry``) then the TrackedObjects, both
    at the frame's stamp.

    ``extra``: (topic, datatype, msgdef, message, log_time) records written first.
    """
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=8192)
        tracks = w.register_msgdef(types.TRACKED_OBJECTS, types.msgdef(types.TRACKED_OBJECTS))
        odom = w.register_msgdef(types.ODOMETRY, types.msgdef(types.ODOMETRY))
        for topic, datatype, msgdef, message, log_time in extra:
            w.write_message(topic, w.register_msgdef(datatype, msgdef), message, log_time=log_time)
        for i, fr in enumerate(frames):
            t = fr.timestamp_ns
            if odometry:
                w.write_message(ODOM, odom, odometry_dict(fr), log_time=t, publish_time=t, sequence=i)
            poly = footprint_every > 0 and i % footprint_every == 0
            w.write_message(TRACKS, tracks, tracked_objects_dict(fr, poly), log_time=t, publish_time=t + 3, sequence=i)
        w.finish()
    return path


def ros2_ids(frames: Sequence[pb.TrackedObjects]) -> list[pb.TrackedObjects]:
    """The frames with track ids as their UUIDs' hex (what a ROS 2 bag of them decodes to)."""
    out = []
    for fr in frames:
        c = pb.TrackedObjects()
        c.CopyFrom(fr)
        for o in c.objects:
            o.track_id = uuid_of_track(o.track_id).hex()
        out.append(c)
    return out


def same_scene(tmp: Path, frames: Sequence[pb.TrackedObjects], lane_map: pb.LaneMap) -> tuple[Path, Path, Path]:
    """The scene as a graphsim.v1 log and as an Autoware bag + Lanelet2 map (the map read back from
    the .osm is the one the graphsim.v1 log carries, so both encodings hold the same scene)."""
    osm = write_lanelet2(lane_map, tmp / "map.osm")
    frames = ros2_ids(frames)
    log = tmp / "scene.mcap"
    with LogWriter(log) as w:
        w.write_map(read_lanelet2(osm), frames[0].timestamp_ns)
        for fr in frames:
            w.write_tracks(fr)
    bag = write_bag(tmp / "scene_bag.mcap", frames)
    return log, bag, osm
