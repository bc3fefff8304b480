"""Fast CDR decoding of ``autoware_perception_msgs/msg/TrackedObjects``, ``nav_msgs/msg/Odometry``
and ``tf2_msgs/msg/TFMessage``.

A generic decoder (``rosbags``' typestore) builds a Python object per nested message: about
1 000 per frame of 100 tracked objects, several milliseconds, more than the whole prediction.
These decoders walk the fixed layout of the messages and keep only what the predictor reads. The
layout is that of the shipped ``.msg`` definitions (``msg/``); a bag whose embedded schema differs
from them is decoded by the typestore instead (:mod:`graphsim.runtime.ros2.bag`).

``TrackedObjects`` has two decoders of the same bytes: the readable reference
(:func:`graphsim.runtime.ros2.cdr_rows.decode_tracked_objects`, one ``struct`` walk per object) and
:func:`decode_tracked_arrays`, what the stream and annotate run: it finds where each object is (one
stride for all objects when they share their classification and footprint counts, checked for every
object at once; else a walk over the counts only) and reads each field of all objects through one
numpy record dtype (:class:`TrackedArrays`). Tests hold the two equal on encoded and random messages.

CDR rules used (classic CDR, as ROS 2 writes it): a 4-byte encapsulation header (``00 01``:
little-endian, ``00 00``: big-endian), then each primitive aligned to its own size counted from
the end of the header; sequences and strings are a ``uint32`` count, strings NUL-terminated.
"""

from __future__ import annotations

import functools
import struct
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError

_KIND_LITTLE = {b"\x00\x01": True, b"\x00\x00": False, b"\x00\x03": True, b"\x00\x02": False}

# per tracked object, after the 16 uuid bytes
COV_BYTES = 36 * 8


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


def encapsulation(data: bytes, what: str) -> tuple[str, int]:
    if len(data) < 4:
        raise GraphsimInputError(f"{what}: {len(data)} bytes, shorter than the 4-byte CDR encapsulation header")
    little = _KIND_LITTLE.get(bytes(data[:2]))
    if little is None:
        raise GraphsimInputError(f"{what}: unknown CDR encapsulation {bytes(data[:2]).hex()}")
    return ("<" if little else ">"), 4


def align(offset: int, size: int) -> int:
    """``offset`` (absolute, header included) rounded up to ``size`` counted from the body start."""
    return offset + (-(offset - 4) % size)


def read_string(data: bytes, e: str, o: int, what: str) -> tuple[str, int]:
    o = align(o, 4)
    (n,) = struct.unpack_from(e + "I", data, o)
    o += 4
    if n == 0 or o + n > len(data):
        raise GraphsimInputError(f"{what}: string of {n} bytes at byte {o - 4} runs past the {len(data)}-byte payload")
    return bytes(data[o : o + n - 1]).decode("utf-8", errors="replace"), o + n


def stamp_of(sec: int, nanosec: int) -> int:
    return sec * 1_000_000_000 + nanosec


# From the pose (8-aligned) to the shape's footprint count: pose 7d, covariance, orientation_availability,
# pad to 8, twist linear 3d, twist angular, covariance, acceleration and covariance, is_stationary,
# shape.type, pad to 4, footprint count. 1 032 bytes; with no footprint points the dimensions follow at once.
KINEMATICS_LAYOUT = "7d288x1x7x3d24x288x336x1xB2xI"
KINEMATICS_BYTES = 1032


@dataclass(frozen=True, eq=False)
class TrackedArrays:
    """What graphsim reads of a ``TrackedObjects`` message, one array row per object (N objects).

    Attributes:
        stamp_ns: ``header.stamp``, ns.
        frame_id: ``header.frame_id``.
        uuid: (N, 16) uint8 ``object_id.uuid``.
        label: (N,) uint8 label of the most probable classification (``0`` UNKNOWN if none).
        position_m: (N, 3) float64 pose position, map frame.
        orientation: (N, 4) float64 pose quaternion (x, y, z, w).
        twist_linear_mps: (N, 3) float64 linear twist, object frame.
        shape_type: (N,) uint8 ``shape.type``.
        footprint_points: (N,) int64 number of ``shape.footprint.points``.
        footprint_extent_m: (N, 2) float64 max - min of the footprint's x and y (0 without points).
        dimensions_m: (N, 3) float64 ``shape.dimensions``.
    """

    stamp_ns: int
    frame_id: str
    uuid: np.ndarray
    label: np.ndarray
    position_m: np.ndarray
    orientation: np.ndarray
    twist_linear_mps: np.ndarray
    shape_type: np.ndarray
    footprint_points: np.ndarray
    footprint_extent_m: np.ndarray
    dimensions_m: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.uuid)
        for name, shape in (
            ("uuid", (n, 16)),
            ("label", (n,)),
            ("position_m", (n, 3)),
            ("orientation", (n, 4)),
            ("twist_linear_mps", (n, 3)),
            ("shape_type", (n,)),
            ("footprint_points", (n,)),
            ("footprint_extent_m", (n, 2)),
            ("dimensions_m", (n, 3)),
        ):
            if getattr(self, name).shape != shape:
                raise ValueError(f"TrackedArrays.{name} has shape {getattr(self, name).shape}, expected {shape}")

    @property
    def num_objects(self) -> int:
        return len(self.uuid)


# Offsets inside one object, from its (8-aligned) kinematics, of what is read.
_TWIST_AT = 56 + COV_BYTES + 8  # after pose, covariance, orientation_availability + padding
_SHAPE_TYPE_AT = 1025
_POINTS_AT = 1028


class _Run(NamedTuple):
    """Consecutive objects of one layout: same classification and footprint point counts and the
    same start alignment, so one record dtype spaced by one stride reads them all."""

    start: int  # absolute offset of the first object
    count: int
    classifications: int
    points: int
    pad: int  # bytes after the classifications up to the 8-aligned kinematics


def _run_dtype(e: str, run: _Run) -> np.dtype:
    """The record of one object of ``run``: the fields graphsim reads at their byte offsets."""
    return _record_dtype(e, run.classifications, run.points, run.pad)


@functools.lru_cache(maxsize=256)
def _record_dtype(e: str, c: int, m: int, pad: int) -> np.dtype:
    """:func:`_run_dtype` by byte order, counts and padding (building a dtype costs more than reading)."""
    kin = 24 + 8 * c + pad
    dims = kin + KINEMATICS_BYTES + 12 * m + (-12 * m) % 8  # the kinematics are 8-aligned, so 8 from there
    fields = {
        "uuid": (("u1", 16), 0),
        "n_cls": (e + "u4", 20),
        "cls": ((np.dtype([("label", "u1"), ("pad", "V3"), ("prob", e + "f4")]), (c,)), 24),
        "pose": ((e + "f8", 7), kin),
        "twist": ((e + "f8", 3), kin + _TWIST_AT),
        "shape_type": ("u1", kin + _SHAPE_TYPE_AT),
        "n_pts": (e + "u4", kin + _POINTS_AT),
        "points": ((e + "f4", (m, 3)), kin + KINEMATICS_BYTES),
        "dims": ((e + "f8", 3), dims),
    }
    return np.dtype(
        {
            "names": list(fields),
            "formats": [f for f, _ in fields.values()],
            "offsets": [o for _, o in fields.values()],
            "itemsize": dims + 24,
        }
    )


def _pad_after_classifications(start: int, classifications: int) -> int:
    end = start + 24 + 8 * classifications
    return align(end, 8) - end


def _walk(data: bytes, e: str, o: int, first: int, count: int, what: str) -> tuple[list[_Run], int]:
    """Runs of objects ``first..count-1`` from byte ``o``, object by object (only the two counts are
    read), and the end offset.

    Raises:
        GraphsimInputError: Truncated bytes or counts that overrun the payload, naming the object.
    """
    size = len(data)
    u32 = struct.Struct(e + "I").unpack_from
    runs: list[_Run] = []
    index = first
    try:
        for index in range(first, count):
            start = o
            (n_cls,) = u32(data, o + 20)
            if n_cls * 8 > size - o - 24:
                raise GraphsimInputError(f"{what}: object {index}: {n_cls} classifications overrun the payload")
            pad = _pad_after_classifications(o, n_cls)
            o += 24 + 8 * n_cls + pad
            (n_pts,) = u32(data, o + _POINTS_AT)
            o += KINEMATICS_BYTES
            if n_pts:
                if n_pts * 12 > size - o:
                    raise GraphsimInputError(f"{what}: object {index}: {n_pts} footprint points overrun the payload")
                o = align(o + 12 * n_pts, 8)
            o += 24
            if o > size:
                raise struct.error("dimensions past the end")
            last = runs[-1] if runs else None
            if last is not None and (last.classifications, last.points, last.pad) == (n_cls, n_pts, pad):
                runs[-1] = last._replace(count=last.count + 1)
            else:
                runs.append(_Run(start, 1, n_cls, n_pts, pad))
    except struct.error as exc:
        raise GraphsimInputError(f"{what}: truncated CDR in object {index} at byte {o} of {size}") from exc
    return runs, o


def _strided(data: bytes, e: str, o: int, count: int, what: str) -> np.ndarray | None:
    """The records of objects 1..``count`` from byte ``o`` (8-aligned) if they all have the counts
    of object 1, so that one stride spaces them; else ``None``.

    Each record is read where the previous one ends if every object had the first one's counts;
    when each has them, that is where each one is (by induction on k).
    """
    (first,), _ = _walk(data, e, o, 1, 2, what)
    rec = np.dtype(_run_dtype(e, first))
    if o + count * rec.itemsize > len(data):
        return None
    out = np.frombuffer(data, dtype=rec, count=count, offset=o)
    if (out["n_cls"] == first.classifications).all() and (out["n_pts"] == first.points).all():
        return out
    return None


def _records(data: bytes, e: str, o: int, count: int, what: str) -> list[np.ndarray]:
    """The objects' records, one array per run of one layout.

    Object 0 may start 4 mod 8 (after the header), the others start 8-aligned. When objects 1..
    share object 1's counts they are one run; when object 0 has those counts too, its bytes are
    copied with its alignment padding dropped in front of theirs, so that all N are one run (one
    copy of the payload costs less than joining two runs field by field). Else objects are walked.
    """
    if count == 0:
        return []
    runs, o = _walk(data, e, o, 0, 1, what)
    first = runs[0]
    if count > 1:
        rest = _strided(data, e, o, count - 1, what)
        if rest is None:
            more, _ = _walk(data, e, o, 1, count, what)
            runs += more
        elif (first.classifications, first.points) == (int(rest["n_cls"][0]), int(rest["n_pts"][0])):
            view = memoryview(data)
            cls_end = first.start + 24 + 8 * first.classifications
            end = o + rest.itemsize * (count - 1)
            relaid = b"".join((view[first.start : cls_end], view[cls_end + first.pad : end]))
            return [np.frombuffer(relaid, dtype=rest.dtype, count=count)]
        else:
            return [np.frombuffer(data, dtype=_run_dtype(e, first), count=1, offset=first.start), rest]
    return [np.frombuffer(data, dtype=_run_dtype(e, r), count=r.count, offset=r.start) for r in runs]


def _best_labels(cls: np.ndarray) -> np.ndarray:
    """(n,) label of each row's most probable classification from (n, C) classification records:
    the first strictly greatest probability above -1 (NaN never wins), 0 when none is; with C == 1
    the one label (as the reference decoder reads them)."""
    n, c = cls.shape
    if c == 0:
        return np.zeros(n, dtype=np.uint8)
    labels = cls["label"]
    if c == 1:
        return labels[:, 0]
    p = cls["prob"]
    p = np.where(p > -1.0, p, -np.inf)  # NaN > -1 is False
    k = np.argmax(p, axis=1)
    rows = np.arange(n)
    return np.where(p[rows, k] > -np.inf, labels[rows, k], 0).astype(np.uint8)


def _extents(points: np.ndarray) -> np.ndarray:
    """(n, 2) max - min of each footprint's x and y (float64, NaN propagating), 0 without points."""
    if points.shape[1] == 0:
        return np.zeros((len(points), 2), dtype=np.float64)
    xy = points[:, :, :2].astype(np.float64)
    with np.errstate(invalid="ignore"):  # inf - inf: NaN, refused downstream as non-finite
        return xy.max(axis=1) - xy.min(axis=1)


def decode_tracked_arrays(data: bytes, what: str = "TrackedObjects") -> TrackedArrays:
    """Decode a CDR ``autoware_perception_msgs/msg/TrackedObjects`` into arrays (vectorised; the
    same values as :mod:`~graphsim.runtime.ros2.cdr_rows`' reference decoder).

    Raises:
        GraphsimInputError: Truncated or inconsistent bytes, naming the object and byte offset.
    """
    e, o = encapsulation(data, what)
    size = len(data)
    try:
        sec, nanosec = struct.unpack_from(e + "iI", data, o)
        frame_id, o = read_string(data, e, o + 8, what)
        o = align(o, 4)
        (count,) = struct.unpack_from(e + "I", data, o)
    except struct.error as exc:
        raise GraphsimInputError(f"{what}: truncated CDR in header at byte {o} of {size}") from exc
    o += 4
    if count * 16 > size - o:
        raise GraphsimInputError(f"{what}: {count} objects cannot fit in the remaining {size - o} bytes")
    runs = _records(data, e, o, count, what)
    columns = [
        (
            r["uuid"],
            _best_labels(r["cls"]),
            r["pose"],
            r["twist"],
            r["shape_type"],
            r["n_pts"],
            _extents(r["points"]),
            r["dims"],
        )
        for r in runs
    ]
    kinds = ((np.uint8, 16), (np.uint8, None), (np.float64, 7), (np.float64, 3), (np.uint8, None), (np.int64, None),
             (np.float64, 2), (np.float64, 3))  # fmt: skip

    def joined(k: int) -> np.ndarray:
        dtype, width = kinds[k]
        if not columns:
            return np.zeros((0,) if width is None else (0, width), dtype=dtype)
        parts = [c[k] for c in columns]
        return (parts[0] if len(parts) == 1 else np.concatenate(parts)).astype(dtype, copy=False)

    uuid, label, pose, twist, shape_type, points, extent, dims = (joined(k) for k in range(len(kinds)))
    return TrackedArrays(
        stamp_ns=stamp_of(sec, nanosec),
        frame_id=frame_id,
        uuid=uuid,
        label=label,
        position_m=pose[:, 0:3],
        orientation=pose[:, 3:7],
        twist_linear_mps=twist,
        shape_type=shape_type,
        footprint_points=points,
        footprint_extent_m=extent,
        dimensions_m=dims,
    )


def decode_odometry(data: bytes, what: str = "Odometry") -> PoseStamp:
    """Decode a CDR ``nav_msgs/msg/Odometry`` (pose in ``header.frame_id``, twist in ``child_frame_id``).

    Raises:
        GraphsimInputError: Truncated or inconsistent bytes.
    """
    e, o = encapsulation(data, what)
    try:
        sec, nanosec = struct.unpack_from(e + "iI", data, o)
        frame_id, o = read_string(data, e, o + 8, what)
        child, o = read_string(data, e, o, what)
        o = align(o, 8)
        px, py, pz, qx, qy, qz, qw = struct.unpack_from(e + "7d", data, o)
        o += 56 + COV_BYTES
        tx, ty, tz = struct.unpack_from(e + "3d", data, o)
        o += 48 + COV_BYTES
        if o > len(data):
            raise struct.error("past the end")
    except struct.error as exc:
        raise GraphsimInputError(f"{what}: truncated CDR at byte {o} of {len(data)}") from exc
    return PoseStamp(stamp_of(sec, nanosec), frame_id, child, (px, py, pz), (qx, qy, qz, qw), (tx, ty, tz))


def decode_tf_message(data: bytes, what: str = "TFMessage") -> list[PoseStamp]:
    """Decode a CDR ``tf2_msgs/msg/TFMessage``: one :class:`PoseStamp` per ``TransformStamped``
    (``header.frame_id`` → ``child_frame_id``, leading ``/`` removed; zero twist: TF carries none).

    Raises:
        GraphsimInputError: Truncated or inconsistent bytes, naming the transform.
    """
    e, o = encapsulation(data, what)
    size = len(data)
    out: list[PoseStamp] = []
    try:
        (count,) = struct.unpack_from(e + "I", data, o)
        o += 4
        if count * 52 > size - o:  # a transform is at least 52 bytes (stamp, two counts, 7 float64)
            raise GraphsimInputError(f"{what}: {count} transforms cannot fit in the remaining {size - o} bytes")
        seven = struct.Struct(e + "7d")
        for _ in range(count):
            o = align(o, 4)
            sec, nanosec = struct.unpack_from(e + "iI", data, o)
            parent, o = read_string(data, e, o + 8, what)
            child, o = read_string(data, e, o, what)
            o = align(o, 8)
            tx, ty, tz, qx, qy, qz, qw = seven.unpack_from(data, o)
            o += 56
            out.append(
                PoseStamp(
                    stamp_of(sec, nanosec),
                    parent.lstrip("/"),
                    child.lstrip("/"),
                    (tx, ty, tz),
                    (qx, qy, qz, qw),
                    (0.0, 0.0, 0.0),
                )
            )
    except struct.error as exc:
        raise GraphsimInputError(f"{what}: truncated CDR in transform {len(out)} at byte {o} of {size}") from exc
    return out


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
