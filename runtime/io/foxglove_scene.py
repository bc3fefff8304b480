"""Foxglove ``SceneUpdate`` messages that draw predictions, so an annotated log opens as a picture.

Every pedestrian of a tracks frame is a cube coloured from green (probability 0) through yellow
(the model's decision threshold) to red (probability 1), grey while it has no prediction yet,
with its probability as a text label.
The lane map is drawn once as lines (lanes, crosswalks, drivable areas) in an entity that never
expires, on its own topic: Foxglove restores the latest message of each topic when the user seeks,
so on the pedestrians' topic the map would vanish after a seek. Entities reuse their ids, so each
message replaces the previous frame's drawing.
"""

from __future__ import annotations

import math

from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.duration_pb2 import Duration
from google.protobuf.timestamp_pb2 import Timestamp

from graphsim.runtime.preprocessing.tracks import Category
from graphsim.runtime.proto import pb

TOPIC_SCENE = "/graphsim/scene"  # pedestrians, one SceneUpdate per tracks frame
TOPIC_SCENE_MAP = "/graphsim/scene_map"  # the lane map, one SceneUpdate per log
PEDESTRIANS_ENTITY = "graphsim-pedestrians"
MAP_ENTITY = "graphsim-map"
_NO_PREDICTION = Color(r=0.6, g=0.6, b=0.6, a=0.8)
_ENTITY_LIFETIME_NS = 1_000_000_000  # a stalled log stops showing stale boxes after 1 s


def probability_color(probability: float, threshold: float = 0.5) -> Color:
    """Green (0) to red (1), yellow at ``threshold``: the colour turns red exactly where the
    ``crossing`` flag turns true."""
    p = min(max(probability, 0.0), 1.0)
    t = min(max(threshold, 1e-6), 1.0 - 1e-6)
    q = 0.5 * p / t if p < t else 0.5 + 0.5 * (p - t) / (1.0 - t)
    return Color(r=min(1.0, 2 * q), g=min(1.0, 2 * (1 - q)), b=0.0, a=0.9)


def _timestamp(ns: int) -> Timestamp:
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def _yaw_quaternion(yaw_rad: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw_rad / 2), w=math.cos(yaw_rad / 2))


def pedestrian_scene(
    tracks: pb.TrackedObjects, predictions: pb.CrossingPredictions, frame_id: str = "map", threshold: float = 0.5
) -> SceneUpdate:
    """One frame's pedestrians as cubes coloured by crossing probability.

    Args:
        tracks: The tracks frame (positions, sizes).
        predictions: Its predictions; pedestrians without one are grey.
        frame_id: Foxglove coordinate frame of the positions (``tracks.frame_id`` if set).
        threshold: The model's decision threshold, drawn yellow.
    """
    probability = {p.track_id: p.probability for p in predictions.pedestrians}
    entity = SceneEntity(
        timestamp=_timestamp(tracks.timestamp_ns),
        frame_id=tracks.frame_id or frame_id,
        id=PEDESTRIANS_ENTITY,
        lifetime=Duration(seconds=0, nanos=_ENTITY_LIFETIME_NS),
    )
    for obj in tracks.objects:
        if obj.category != Category.PEDESTRIAN:
            continue
        p = probability.get(obj.track_id)
        height = obj.height or 1.7
        pose = Pose(position=Vector3(x=obj.x, y=obj.y, z=height / 2), orientation=_yaw_quaternion(obj.yaw))
        entity.cubes.append(
            CubePrimitive(
                pose=pose,
                size=Vector3(x=max(obj.length, 0.3), y=max(obj.width, 0.3), z=height),
                color=_NO_PREDICTION if p is None else probability_color(p, threshold),
            )
        )
        label = f"{obj.track_id} {'–' if p is None else f'{p:.2f}'}"
        entity.texts.append(
            TextPrimitive(
                pose=Pose(position=Vector3(x=obj.x, y=obj.y, z=height + 0.5), orientation=Quaternion(w=1.0)),
                billboard=True,
                font_size=14.0,
                scale_invariant=True,
                color=Color(r=1.0, g=1.0, b=1.0, a=1.0),
                text=label,
            )
        )
    return SceneUpdate(entities=[entity])


def map_scene(lane_map: pb.LaneMap, timestamp_ns: int, frame_id: str = "map") -> SceneUpdate:
    """The lane map as lines: lane centrelines (white), crosswalks (yellow), drivable areas (grey)."""
    entity = SceneEntity(timestamp=_timestamp(timestamp_ns), frame_id=lane_map.frame_id or frame_id, id=MAP_ENTITY)
    pose = Pose(position=Vector3(), orientation=Quaternion(w=1.0))

    def line(points: list[pb.Point2], color: Color, closed: bool) -> LinePrimitive:
        kind = LinePrimitive.Type.LINE_LOOP if closed else LinePrimitive.Type.LINE_STRIP
        return LinePrimitive(
            type=kind,
            pose=pose,
            thickness=2.0,
            scale_invariant=True,
            points=[Point3(x=p.x, y=p.y, z=0.0) for p in points],
            color=color,
        )

    for poly in lane_map.drivable_areas:
        entity.lines.append(line(list(poly.points), Color(r=0.5, g=0.5, b=0.5, a=0.6), closed=True))
    for lane in lane_map.lanes:
        entity.lines.append(line(list(lane.centerline), Color(r=1.0, g=1.0, b=1.0, a=0.5), closed=False))
    for poly in lane_map.crosswalks:
        entity.lines.append(line(list(poly.points), Color(r=1.0, g=0.85, b=0.0, a=0.9), closed=True))
    return SceneUpdate(entities=[entity])
