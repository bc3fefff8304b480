"""Autoware tracks and ego poses to ``graphsim.v1`` frames, and graphsim messages to ROS 2 ones.

Field mapping (``autoware_perception_msgs/msg/TrackedObject`` → ``graphsim.v1.TrackedObject``):

- ``object_id.uuid`` → ``track_id``: the 16 bytes as 32 lower-case hex digits;
- the most probable ``classification[].label`` → ``category`` (:data:`CATEGORY_OF_LABEL`;
  ``PEDESTRIAN`` makes the object a prediction target);
- ``kinematics.pose_with_covariance.pose`` → ``x``, ``y``, ``z`` and ``yaw`` (the quaternion's
  heading about +z);
- ``kinematics.twist_with_covariance.twist.linear`` (object frame, as Autoware's tracker
  publishes it) → ``vx``, ``vy`` rotated into the map frame;
- ``shape``: ``BOUNDING_BOX`` ``dimensions`` x / y / z → ``length`` / ``width`` / ``height``;
  ``CYLINDER`` → diameter ``dimensions.x`` for both; ``POLYGON`` → the footprint's extent along the
  object's x and y axes.

The ego is the latest ``nav_msgs/msg/Odometry`` (or TF ``map → base_link`` transform) at or before
the tracks frame's stamp; its box size is not in either message and comes from the options.
"""

from __future__ import annotations

import math
import struct
import uuid as uuidlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.tracks import FrameFields
from graphsim.runtime.proto import pb
from graphsim.runtime.ros2 import types
from graphsim.runtime.ros2.cdr import PoseStamp, TrackedArrays
from graphsim.runtime.ros2.cdr_rows import TrackedRow

# autoware_perception_msgs/msg/ObjectClassification labels
UNKNOWN, CAR, TRUCK, BUS, TRAILER, MOTORCYCLE, BICYCLE, PEDESTRIAN = range(8)
SHAPE_BOX, SHAPE_CYLINDER, SHAPE_POLYGON = range(3)

CATEGORY_OF_LABEL: dict[int, int] = {
    CAR: pb.VEHICLE,
    TRUCK: pb.VEHICLE,
    BUS: pb.VEHICLE,
    TRAILER: pb.VEHICLE,
    MOTORCYCLE: pb.VEHICLE,  # moves with vehicle speeds and in vehicle lanes
    BICYCLE: pb.BICYCLE,
    PEDESTRIAN: pb.PEDESTRIAN,
}  # anything else (UNKNOWN, ANIMAL, radar classes, future labels): OTHER

LABEL_OF_CATEGORY: dict[int, int] = {pb.VEHICLE: CAR, pb.BICYCLE: BICYCLE, pb.PEDESTRIAN: PEDESTRIAN, pb.OTHER: UNKNOWN}


@dataclass(frozen=True)
class EgoOptions:
    """Where the ego comes from and what is not in its messages.

    Attributes:
        track_id: The ego's ``track_id`` in graphsim frames.
        length_m: Ego box length, m (Odometry and TF carry no size).
        width_m: Ego box width, m.
        max_age_s: The newest ego pose may be at most this much older than the tracks frame
            (or newer, for clock skew between the two publishers); else the frame has no ego
            and is refused as malformed.
    """

    track_id: str = "ego"
    length_m: float = 4.5
    width_m: float = 1.8
    max_age_s: float = 0.2

    def __post_init__(self) -> None:
        if not self.track_id:
            raise GraphsimInputError("ego track_id must not be empty")
        if not (self.length_m >= 0 and self.width_m >= 0):
            raise GraphsimInputError(f"ego length_m / width_m must be >= 0, got {self.length_m} / {self.width_m}")
        if not self.max_age_s > 0:
            raise GraphsimInputError(f"ego max_age_s must be > 0, got {self.max_age_s}")


def uuid_of_track(track_id: str) -> bytes:
    """The 16 UUID bytes of a graphsim track id: its own bytes when it is 32 hex digits (the
    inverse of the hex track ids of decoded frames), else a name-based UUID (RFC 4122 version 5) of the id."""
    if len(track_id) == 32:
        try:
            return bytes.fromhex(track_id)
        except ValueError:
            pass
    return uuidlib.uuid5(uuidlib.NAMESPACE_URL, "graphsim-track:" + track_id).bytes


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _field_bytes(tag: int, payload: bytes) -> bytes:
    return bytes([tag]) + _varint(len(payload)) + payload


# graphsim.v1.TrackedObject with a 32-character track id, as protobuf wire bytes after its
# TrackedObjects field tag and length: track_id (1), category (2), then x, y, z, yaw, vx, vy, length,
# width, height (3-11) as doubles. 117 bytes, so its length prefix is one byte (0x75).
_DOUBLE_TAGS = tuple((n << 3) | 1 for n in range(3, 12))
_OBJECT_TEMPLATE = np.frombuffer(
    bytes([0x22, 117, 0x0A, 32]) + b"0" * 32 + bytes([0x10, 0]) + b"".join(bytes([t]) + bytes(8) for t in _DOUBLE_TAGS),
    dtype=np.uint8,
)
_ID_AT, _CATEGORY_AT = 4, 37
_DOUBLES_AT = np.array([39 + 9 * k + j for k in range(9) for j in range(8)])  # the 72 bytes of the doubles
_CATEGORY = np.array([CATEGORY_OF_LABEL.get(label, pb.OTHER) for label in range(256)], dtype=np.uint8)


def _check_frame(stamp_ns: int, ego: PoseStamp | None, options: EgoOptions, what: str) -> PoseStamp:
    """The frame's ego pose; refuse a stamp before 1970 (graphsim times are unsigned), a missing
    ego pose, or one further than ``options.max_age_s`` from ``stamp_ns``."""
    if stamp_ns < 0:
        raise GraphsimInputError(f"{what}: header.stamp {stamp_ns} ns is negative (before 1970)")
    if ego is None:
        raise GraphsimInputError(f"{what}: no ego pose received before this tracks frame")
    if abs(stamp_ns - ego.stamp_ns) > options.max_age_s * 1e9:
        raise GraphsimInputError(
            f"{what}: the latest ego pose (stamp {ego.stamp_ns}) is {(stamp_ns - ego.stamp_ns) / 1e9:.3f} s from "
            f"the tracks frame (stamp {stamp_ns}), more than max_age_s {options.max_age_s}"
        )
    return ego


def _ego_yaw(ego: PoseStamp) -> float:
    """The heading about +z of the ego's quaternion, rad (scalar math: both frame paths call it)."""
    x, y, z, w = ego.orientation
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _ego_object_bytes(ego: PoseStamp, options: EgoOptions) -> bytes:
    """The wire bytes of the ego's ``TrackedObject`` (map-frame velocity, box from ``options``)."""
    t3, t4, t5, t6, t7, t8, t9, t10, _ = _DOUBLE_TAGS
    yaw = _ego_yaw(ego)
    c, s = math.cos(yaw), math.sin(yaw)
    lx, ly, _ = ego.twist_linear_mps
    px, py, pz = ego.position_m
    return (
        _field_bytes(0x0A, options.track_id.encode())
        + bytes([0x10, pb.VEHICLE])
        + struct.pack(
            "<" + "Bd" * 8,
            t3,
            px,
            t4,
            py,
            t5,
            pz,
            t6,
            yaw,
            t7,
            c * lx - s * ly,
            t8,
            s * lx + c * ly,
            t9,
            options.length_m,
            t10,
            options.width_m,
        )
    )


def sizes_m(tracked: TrackedArrays) -> np.ndarray:
    """(N, 3) length, width, height of each object by its shape (the module docstring's mapping)."""
    d = tracked.dimensions_m
    out = d.copy()
    if not tracked.shape_type.any():  # all boxes, the common frame
        return out
    cylinder = tracked.shape_type == SHAPE_CYLINDER
    out[cylinder, 1] = d[cylinder, 0]
    polygon = (tracked.shape_type == SHAPE_POLYGON) & (tracked.footprint_points > 0)
    out[polygon, 0:2] = tracked.footprint_extent_m[polygon]
    return out


def _yaw_rad(orientation: np.ndarray) -> np.ndarray:
    """(N,) yaw about z of (N, 4) x, y, z, w quaternions (non-finite stays non-finite, without warnings)."""
    with np.errstate(all="ignore"):
        x, y, z, w = orientation.T
        return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _object_values(tracked: TrackedArrays) -> np.ndarray:
    """(N, 9) float64 x, y, z, yaw, vx, vy (map frame), length, width, height of each object.

    Non-finite input stays non-finite (the frame is then refused naming the track), without warnings.
    """
    values = np.empty((tracked.num_objects, 9), dtype="<f8")
    yaw = _yaw_rad(tracked.orientation)
    with np.errstate(all="ignore"):
        c, s = np.cos(yaw), np.sin(yaw)
        lx, ly = tracked.twist_linear_mps[:, 0], tracked.twist_linear_mps[:, 1]
        values[:, 0:3] = tracked.position_m
        values[:, 3] = yaw
        values[:, 4] = c * lx - s * ly
        values[:, 5] = s * lx + c * ly
        values[:, 6:9] = sizes_m(tracked)
    return values


def _track_ids(tracked: TrackedArrays) -> list[str]:
    """Each object's track id: its 16 uuid bytes as 32 lower-case hex digits (``uuid.hex()``'s form)."""
    hex_ids = tracked.uuid.tobytes().hex()  # bytes.hex: C speed
    return [hex_ids[k : k + 32] for k in range(0, len(hex_ids), 32)]


def tracks_fields(tracked: TrackedArrays, ego: PoseStamp | None, options: EgoOptions, what: str) -> FrameFields:
    """The graphsim frame of one Autoware tracks frame and the ego pose, as the fields the
    predictor's state validates: the same values as :func:`tracks_pb_bytes` parsed, without protobuf.

    Raises:
        GraphsimInputError: As :func:`tracks_pb_bytes`.
    """
    ego = _check_frame(tracked.stamp_ns, ego, options, what)
    n = tracked.num_objects
    values = np.empty((5, n + 1), dtype=np.float64)  # x, y, yaw, length, width; the ego first
    values[:, 0] = (ego.position_m[0], ego.position_m[1], _ego_yaw(ego), options.length_m, options.width_m)
    # Only the five fields the frame keeps (no z, velocity or height): the values _object_values gives.
    values[0:2, 1:] = tracked.position_m[:, 0:2].T
    values[2, 1:] = _yaw_rad(tracked.orientation)
    values[3:5, 1:] = sizes_m(tracked)[:, 0:2].T
    category = np.empty(n + 1, dtype=np.uint8)
    category[0] = pb.VEHICLE
    category[1:] = _CATEGORY[tracked.label]
    return FrameFields(int(tracked.stamp_ns), (options.track_id, *_track_ids(tracked)), category, values)


def tracks_pb_bytes(tracked: TrackedArrays, ego: PoseStamp | None, options: EgoOptions, what: str) -> bytes:
    """The serialised ``graphsim.v1.TrackedObjects`` of one Autoware tracks frame and the ego pose.

    Written straight as protobuf wire bytes, all objects at once (one fixed 119-byte record each):
    building the message field by field costs more than the whole CDR decode.

    Raises:
        GraphsimInputError: A negative stamp, no ego pose, or one further than ``options.max_age_s``
            from the frame.
    """
    ego = _check_frame(tracked.stamp_ns, ego, options, what)
    n = tracked.num_objects
    out = np.empty((n, len(_OBJECT_TEMPLATE)), dtype=np.uint8)
    out[:] = _OBJECT_TEMPLATE
    hex_ids = tracked.uuid.tobytes().hex().encode("ascii")
    out[:, _ID_AT : _ID_AT + 32] = np.frombuffer(hex_ids, dtype=np.uint8).reshape(n, 32)
    out[:, _CATEGORY_AT] = _CATEGORY[tracked.label]
    out[:, _DOUBLES_AT] = _object_values(tracked).view(np.uint8)
    head = (
        b"\x08"
        + _varint(int(tracked.stamp_ns))
        + _field_bytes(0x12, tracked.frame_id.encode())
        + _field_bytes(0x1A, _ego_object_bytes(ego, options))
    )
    return head + out.tobytes()


def to_proto(tracked: TrackedArrays, ego: PoseStamp | None, options: EgoOptions, what: str) -> pb.TrackedObjects:
    """:func:`tracks_pb_bytes` as a message."""
    msg = pb.TrackedObjects()
    msg.ParseFromString(tracks_pb_bytes(tracked, ego, options, what))
    return msg


def rows_of_message(message: Any) -> tuple[int, str, list[TrackedRow]]:
    """:func:`~graphsim.runtime.ros2.cdr_rows.decode_tracked_objects`'s result from a typestore message
    (the generic path, for bags whose embedded definition differs from the shipped one)."""
    rows = []
    for obj in message.objects:
        label, best = UNKNOWN, -1.0
        for k in obj.classification:
            if k.probability > best:
                label, best = int(k.label), float(k.probability)
        k = obj.kinematics
        p, q = k.pose_with_covariance.pose.position, k.pose_with_covariance.pose.orientation
        t = k.twist_with_covariance.twist.linear
        shape = obj.shape
        rows.append(
            TrackedRow(
                bytes(np.asarray(obj.object_id.uuid, dtype=np.uint8)),
                label,
                (p.x, p.y, p.z),
                (q.x, q.y, q.z, q.w),
                (t.x, t.y, t.z),
                int(shape.type),
                tuple((float(pt.x), float(pt.y)) for pt in shape.footprint.points),
                (shape.dimensions.x, shape.dimensions.y, shape.dimensions.z),
            )
        )
    return _stamp_ns(message.header), message.header.frame_id, rows


def _stamp_ns(header: Any) -> int:
    """A typestore ``std_msgs/msg/Header``'s stamp, ns."""
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def pose_of_odometry_message(message: Any) -> PoseStamp:
    """A :class:`PoseStamp` of a typestore ``Odometry``."""
    p, q, t = message.pose.pose.position, message.pose.pose.orientation, message.twist.twist.linear
    return PoseStamp(
        _stamp_ns(message.header),
        message.header.frame_id,
        message.child_frame_id,
        (p.x, p.y, p.z),
        (q.x, q.y, q.z, q.w),
        (t.x, t.y, t.z),
    )


def poses_of_tf_message(message: Any, parent: str, child: str) -> list[PoseStamp]:
    """The ``parent → child`` transforms of a typestore ``TFMessage`` (direct ones only)."""
    out = []
    for tr in message.transforms:
        if tr.header.frame_id.lstrip("/") == parent and tr.child_frame_id.lstrip("/") == child:
            v, q = tr.transform.translation, tr.transform.rotation
            out.append(
                PoseStamp(
                    _stamp_ns(tr.header),
                    parent,
                    child,
                    (v.x, v.y, v.z),
                    (q.x, q.y, q.z, q.w),
                    (0.0, 0.0, 0.0),
                )
            )
    return out


# --- graphsim -> ROS 2 messages ---------------------------------------------------------------


def _time(stamp_ns: int) -> Any:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return types.message_class("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec)


def _header(stamp_ns: int, frame_id: str) -> Any:
    return types.message_class("std_msgs/msg/Header")(stamp=_time(stamp_ns), frame_id=frame_id)


def _uuid(track_id: str) -> Any:
    return types.message_class("unique_identifier_msgs/msg/UUID")(
        uuid=np.frombuffer(uuid_of_track(track_id), dtype=np.uint8).copy()
    )


def _quaternion(yaw: float) -> Any:
    return types.message_class("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def _vec3(x: float, y: float, z: float) -> Any:
    return types.message_class("geometry_msgs/msg/Vector3")(x=float(x), y=float(y), z=float(z))


def _cov() -> np.ndarray:
    return np.zeros(36, dtype=np.float64)


def _body_velocity(o: pb.TrackedObject) -> tuple[float, float]:
    vx = o.vx if o.HasField("vx") else 0.0
    vy = o.vy if o.HasField("vy") else 0.0
    c, s = math.cos(o.yaw), math.sin(o.yaw)
    return c * vx + s * vy, -s * vx + c * vy


def _twist(o: pb.TrackedObject) -> Any:
    """``geometry_msgs/msg/TwistWithCovariance`` of ``o``'s velocity in its body frame (no covariance)."""
    t = types.message_class
    bx, by = _body_velocity(o)
    return t("geometry_msgs/msg/TwistWithCovariance")(
        twist=t("geometry_msgs/msg/Twist")(linear=_vec3(bx, by, 0.0), angular=_vec3(0, 0, 0)), covariance=_cov()
    )


def _pose(o: pb.TrackedObject) -> Any:
    t = types.message_class
    return t("geometry_msgs/msg/Pose")(
        position=t("geometry_msgs/msg/Point")(x=o.x, y=o.y, z=o.z), orientation=_quaternion(o.yaw)
    )


def tracked_objects_message(msg: pb.TrackedObjects) -> Any:
    """The Autoware ``TrackedObjects`` of a graphsim frame (the ego left out: it is the Odometry).

    Track ids map to UUIDs by :func:`uuid_of_track`; categories to the first Autoware label of
    :data:`LABEL_OF_CATEGORY`; velocities into the object frame; boxes to ``BOUNDING_BOX``.
    """
    t = types.message_class
    objects = []
    for o in msg.objects:
        kin = t("autoware_perception_msgs/msg/TrackedObjectKinematics")(
            pose_with_covariance=t("geometry_msgs/msg/PoseWithCovariance")(pose=_pose(o), covariance=_cov()),
            orientation_availability=2,
            twist_with_covariance=_twist(o),
            acceleration_with_covariance=t("geometry_msgs/msg/AccelWithCovariance")(
                accel=t("geometry_msgs/msg/Accel")(linear=_vec3(0, 0, 0), angular=_vec3(0, 0, 0)), covariance=_cov()
            ),
            is_stationary=False,
        )
        objects.append(
            t("autoware_perception_msgs/msg/TrackedObject")(
                object_id=_uuid(o.track_id),
                existence_probability=1.0,
                classification=[
                    t("autoware_perception_msgs/msg/ObjectClassification")(
                        label=LABEL_OF_CATEGORY.get(o.category, UNKNOWN), probability=1.0
                    )
                ],
                kinematics=kin,
                shape=t("autoware_perception_msgs/msg/Shape")(
                    type=SHAPE_BOX,
                    footprint=t("geometry_msgs/msg/Polygon")(points=[]),
                    dimensions=_vec3(o.length, o.width, o.height),
                ),
            )
        )
    return t(types.TRACKED_OBJECTS)(header=_header(msg.timestamp_ns, msg.frame_id or "map"), objects=objects)


def odometry_message(msg: pb.TrackedObjects, child_frame_id: str = "base_link") -> Any:
    """The ``nav_msgs/msg/Odometry`` of a graphsim frame's ego."""
    t = types.message_class
    e = msg.ego
    return t(types.ODOMETRY)(
        header=_header(msg.timestamp_ns, msg.frame_id or "map"),
        child_frame_id=child_frame_id,
        pose=t("geometry_msgs/msg/PoseWithCovariance")(pose=_pose(e), covariance=_cov()),
        twist=_twist(e),
    )


def predictions_message(predictions: pb.CrossingPredictions, frame_id: str) -> Any:
    """The ``graphsim_msgs/msg/CrossingPredictions`` of a graphsim answer."""
    t = types.message_class
    return t(types.CROSSING_PREDICTIONS)(
        header=_header(predictions.timestamp_ns, frame_id),
        model_id=predictions.model_id,
        pedestrians=[
            t(types.PEDESTRIAN_CROSSING)(object_id=_uuid(p.track_id), probability=p.probability, crossing=p.crossing)
            for p in predictions.pedestrians
        ],
    )
