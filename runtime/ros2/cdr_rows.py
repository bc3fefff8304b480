"""``TrackedObjects`` one row per object: :class:`TrackedRow`, the readable reference CDR decoder
(:func:`decode_tracked_objects`, one ``struct`` walk per object) and :func:`arrays_of_rows`, the rows
as the :class:`~graphsim.runtime.ros2.cdr.TrackedArrays` the vectorised decoder gives.

The stream and annotate run the vectorised :func:`~graphsim.runtime.ros2.cdr.decode_tracked_arrays`;
tests hold it equal to this decoder on encoded and random messages. Rows are also what the generic
(typestore) path of bags whose schema differs from the shipped one builds
(:func:`~graphsim.runtime.ros2.convert.rows_of_message`).
"""

from __future__ import annotations

import struct
from typing import NamedTuple

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.ros2.cdr import (
    KINEMATICS_BYTES,
    KINEMATICS_LAYOUT,
    TrackedArrays,
    align,
    encapsulation,
    read_string,
    stamp_of,
)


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
    e, o = encapsulation(data, what)
    size = len(data)
    index = -1
    try:
        sec, nanosec = struct.unpack_from(e + "iI", data, o)
        frame_id, o = read_string(data, e, o + 8, what)
        o = align(o, 4)
        (count,) = struct.unpack_from(e + "I", data, o)
        o += 4
        if count * 16 > size - o:
            raise GraphsimInputError(f"{what}: {count} objects cannot fit in the remaining {size - o} bytes")
        head = struct.Struct(e + "16s4xI")  # uuid, existence_probability, classification count
        cls = struct.Struct(e + "B3xf")
        kin = struct.Struct(e + KINEMATICS_LAYOUT)
        kin_dims = struct.Struct(e + KINEMATICS_LAYOUT + "3d")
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
            o = align(o, 8)
            if size - o >= KINEMATICS_BYTES + 24:
                px, py, pz, qx, qy, qz, qw, tx, ty, tz, shape_type, n_pts, dx, dy, dz = kin_dims.unpack_from(data, o)
            else:
                px, py, pz, qx, qy, qz, qw, tx, ty, tz, shape_type, n_pts = kin.unpack_from(data, o)
                dx = dy = dz = 0.0
            o += KINEMATICS_BYTES
            footprint: tuple[tuple[float, float], ...] = ()
            if n_pts:
                if n_pts * 12 > size - o:
                    raise GraphsimInputError(f"{what}: object {index}: {n_pts} footprint points overrun the payload")
                footprint = tuple(pt.unpack_from(data, o + 12 * k)[:2] for k in range(n_pts))
                o = align(o + 12 * n_pts, 8)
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
    return stamp_of(sec, nanosec), frame_id, rows


def arrays_of_rows(stamp_ns: int, frame_id: str, rows: list[TrackedRow]) -> TrackedArrays:
    """:class:`TrackedArrays` of reference rows (the generic decoder's, or :func:`decode_tracked_objects`')."""
    n = len(rows)

    def column(values: list, dtype: type, width: int | None = None) -> np.ndarray:
        shape = (n,) if width is None else (n, width)
        return np.array(values, dtype=dtype).reshape(shape)

    extents = np.zeros((n, 2), dtype=np.float64)
    for k, r in enumerate(rows):
        if r.footprint_m:
            xy = np.array(r.footprint_m, dtype=np.float64)
            with np.errstate(invalid="ignore"):  # inf - inf: NaN, refused downstream as non-finite
                extents[k] = xy.max(axis=0) - xy.min(axis=0)
    return TrackedArrays(
        stamp_ns=stamp_ns,
        frame_id=frame_id,
        uuid=np.frombuffer(b"".join(r.uuid for r in rows), dtype=np.uint8).reshape(n, 16).copy(),
        label=column([r.label for r in rows], np.uint8),
        position_m=column([r.position_m for r in rows], np.float64, 3),
        orientation=column([r.orientation for r in rows], np.float64, 4),
        twist_linear_mps=column([r.twist_linear_mps for r in rows], np.float64, 3),
        shape_type=column([r.shape_type for r in rows], np.uint8),
        footprint_points=column([len(r.footprint_m) for r in rows], np.int64),
        footprint_extent_m=extents,
        dimensions_m=column([r.dimensions_m for r in rows], np.float64, 3),
    )
