"""Fast CDR decoding of ``autoware_perception_msgs/msg/TrackedObjects`` and ``nav_msgs/msg/Odometry``.

A generic decoder (``rosbags``' typestore) builds a Python object per nested message: about
1 000 per frame of 100 tracked objects, several milliseconds, more than the whole prediction.
These decoders walk the fixed layout of the two messages with ``struct`` and keep only what the
predictor reads. The layout is that of the shipped ``.msg`` definitions (``msg/``); a bag whose
embedded schema differs from them is decoded by the typestore instead (:mod:`graphsim.runtime.ros2.bag`).

CDR rules used (classic CDR, as ROS 2 writes it): a 4-byte encapsulation header (``00 01``:
little-endian, ``00 00``: big-endian), then each primitive aligned to its own size counted from
the end of the header; sequences and strings are a ``uint32`` count, strings NUL-terminated.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import NamedTuple

from graphsim.runtime.common.errors import GraphsimInputError

_KIND_LITTLE = {b"\x00\x01": True, b"\x00\x00": False, b"\x00\x03": True, b"\x00\x02": False}

# per tracked object, after the 16 uuid bytes
_COV_BYTES = 36 * 8


class TrackedRow(NamedTuple):
    """What graphsim reads of one ``TrackedObject``.

    Attributes:
        uuid: The 16 bytes of ``object_id.uuid``.
        label: ``classification[k].label`` of the most probable class (``0`` UNKNOWN if none).
        position_m: ``kinematics.pose_with_covariance.pose.position`` (x, y, z), map frame.
        orientation: The pose's quaternion (x, y, z, w).
        twist_linear_mps: ``kinematics.twist_with_covariance.twist.linear`` (x, y, z), object frame.
        shape_type: ``shape.type`` (0 box, 1 cylinder, 2 polygon).
        footprint_m: ``shape.footprint.points`` as ((x, y), ...), object frame.
        dimensions_m: ``shape.dimensions`` (x, y, z).
    """

    uuid: bytes
    label: int
    position_m: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    twist_linear_mps: tuple[float, float, float]
    shape_type: int
    footprint_m: tuple[tuple[float, float], ...]
    dimensions_m: tuple[float, float, float]


@dataclass(frozen=True)
class PoseStamp:
    """A stamped pose and twist (an ``Odometry``, or a TF transform with zero twist).

    Attributes:
        stamp_ns: ``header.stamp``, ns.
        frame_id: ``header.frame_id``.
        child_frame_id: The moving frame (``base_link``).
        position_m: (x, y, z) in ``frame_id``.
        orientation: Quaternion (x, y, z, w).
        twist_linear_mps: Linear velocity (x, y, z) in ``child_frame_id``.
    """

    stamp_ns: int
    frame_id: str
    child_frame_id: str
    position_m: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    twist_linear_mps: tuple[float, float, float]


def _header(data: bytes, what: str) -> tuple[str, int]:
    if len(data) < 4:
        raise GraphsimInputError(f"{what}: {len(data)} bytes, shorter than the 4-byte CDR encapsulation header")
    little = _KIND_LITTLE.get(bytes(data[:2]))
    if little is None:
        raise GraphsimInputError(f"{what}: unknown CDR encapsulation {bytes(data[:2]).hex()}")
    return ("<" if little else ">"), 4


def _align(offset: int, size: int) -> int:
    """``offset`` (absolute, header included) rounded up to ``size`` counted from the body start."""
    return offset + (-(offset - 4) % size)


def _string(data: bytes, e: str, o: int, what: str) -> tuple[str, int]:
    o = _align(o, 4)
    (n,) = struct.unpack_from(e + "I", data, o)
    o += 4
    if n == 0 or o + n > len(data):
        raise GraphsimInputError(f"{what}: string of {n} bytes at byte {o - 4} runs past the {len(data)}-byte payload")
    return bytes(data[o : o + n - 1]).decode("utf-8", errors="replace"), o + n


def _stamp_ns(sec: int, nanosec: int) -> int:
    return sec * 1_000_000_000 + nanosec


# From the pose (8-aligned) to the shape's footprint count: pose 7d, covariance, orientation_availability,
# pad to 8, twist linear 3d, twist angular, covariance, acceleration and covariance, is_stationary,
# shape.type, pad to 4, footprint count. 1 032 bytes; with no footprint points the dimensions follow at once.
_KINEMATICS = "7d288x1x7x3d24x288x336x1xB2xI"
_KINEMATICS_BYTES = 1032


def decode_tracked_objects(data: bytes, what: str = "TrackedObjects") -> tuple[int, str, list[TrackedRow]]:
    """Decode a CDR ``autoware_perception_msgs/msg/TrackedObjects``.

    Args:
        data: The payload with its encapsulation header.
        what: Names the message in errors (topic, record).

    Returns:
        ``(header.stamp in ns, header.frame_id, rows)``.

    Raises:
        GraphsimInputError: Truncated or inconsistent bytes, naming the object and byte offset.
    """
    e, o = _header(data, what)
    size = len(data)
    index = -1
    try:
        sec, nanosec = struct.unpack_from(e + "iI", data, o)
        frame_id, o = _string(data, e, o + 8, what)
        o = _align(o, 4)
        (count,) = struct.unpack_from(e + "I", data, o)
        o += 4
        if count * 16 > size - o:
            raise GraphsimInputError(f"{what}: {count} objects cannot fit in the remaining {size - o} bytes")
        head = struct.Struct(e + "16s4xI")  # uuid, existence_probability, classification count
        cls = struct.Struct(e + "B3xf")
        kin = struct.Struct(e + _KINEMATICS)
        kin_dims = struct.Struct(e + _KINEMATICS + "3d")
        vec3 = struct.Struct(e + "3d")
        pt = struct.Struct(e + "3f")
        rows = []
        append = rows.append
        for index in range(count):
            # an object starts 4-aligned (after the count, or the previous one's float64 dimensions),
            # so the float32 after its 16 uuid bytes needs no padding
            uuid, n_cls = head.unpack_from(data, o)
            o += 24
            if n_cls == 1:
                label = data[o]
                o += 8
            else:
                if n_cls * 8 > size - o:
                    raise GraphsimInputError(f"{what}: object {index}: {n_cls} classifications overrun the payload")
                label, best = 0, -1.0
                for _ in range(n_cls):
                    lab, prob = cls.unpack_from(data, o)
                    o += 8
                    if prob > best:
                        label, best = lab, prob
            o = _align(o, 8)
            if size - o >= _KINEMATICS_BYTES + 24:
                px, py, pz, qx, qy, qz, qw, tx, ty, tz, shape_type, n_pts, dx, dy, dz = kin_dims.unpack_from(data, o)
            else:
                px, py, pz, qx, qy, qz, qw, tx, ty, tz, shape_type, n_pts = kin.unpack_from(data, o)
                dx = dy = dz = 0.0
            o += _KINEMATICS_BYTES
            footprint: tuple[tuple[float, float], ...] = ()
            if n_pts:
                if n_pts * 12 > size - o:
                    raise GraphsimInputError(f"{what}: object {index}: {n_pts} footprint points overrun the payload")
                footprint = tuple(pt.unpack_from(data, o + 12 * k)[:2] for k in range(n_pts))
                o = _align(o + 12 * n_pts, 8)
                dx, dy, dz = vec3.unpack_from(data, o)
            elif size - o < 24:
                raise struct.error("dimensions past the end")
            o += 24
            append(
                TrackedRow(
                    uuid, label, (px, py, pz), (qx, qy, qz, qw), (tx, ty, tz), shape_type, footprint, (dx, dy, dz)
                )
            )
    except (struct.error, IndexError) as exc:
        where = "header" if index < 0 else f"object {index}"
        raise GraphsimInputError(f"{what}: truncated CDR in {where} at byte {o} of {size}") from exc
    return _stamp_ns(sec, nanosec), frame_id, rows


def decode_odometry(data: bytes, what: str = "Odometry") -> PoseStamp:
    """Decode a CDR ``nav_msgs/msg/Odometry`` (pose in ``header.frame_id``, twist in ``child_frame_id``).

    Raises:
        GraphsimInputError: Truncated or inconsistent bytes.
    """
    e, o = _header(data, what)
    try:
        sec, nanosec = struct.unpack_from(e + "iI", data, o)
        frame_id, o = _string(data, e, o + 8, what)
        child, o = _string(data, e, o, what)
        o = _align(o, 8)
        px, py, pz, qx, qy, qz, qw = struct.unpack_from(e + "7d", data, o)
        o += 56 + _COV_BYTES
        tx, ty, tz = struct.unpack_from(e + "3d", data, o)
        o += 48 + _COV_BYTES
        if o > len(data):
            raise struct.error("past the end")
    except struct.error as exc:
        raise GraphsimInputError(f"{what}: truncated CDR at byte {o} of {len(data)}") from exc
    return PoseStamp(_stamp_ns(sec, nanosec), frame_id, child, (px, py, pz), (qx, qy, qz, qw), (tx, ty, tz))


def encode_crossing_predictions(
    stamp_ns: int, frame_id: str, model_id: str, pedestrians: list[tuple[bytes, float, bool]]
) -> bytes:
    """CDR (little-endian) ``graphsim_msgs/msg/CrossingPredictions``: header, model id, then per
    pedestrian (16 uuid bytes, probability, crossing)."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    out = bytearray(b"\x00\x01\x00\x00")
    out += struct.pack("<iI", sec, nanosec)
    for text in (frame_id, model_id):
        raw = text.encode("utf-8")
        out += b"\x00" * (-(len(out) - 4) % 4)
        out += struct.pack("<I", len(raw) + 1) + raw + b"\x00"
    out += b"\x00" * (-(len(out) - 4) % 4)
    out += struct.pack("<I", len(pedestrians))
    for uuid, probability, crossing in pedestrians:
        out += uuid  # uint8[16]: no alignment, right after the previous element's bool
        out += b"\x00" * (-(len(out) - 4) % 4)
        out += struct.pack("<f?", probability, crossing)
    return bytes(out)
