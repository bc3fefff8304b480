"""Tracks as numpy arrays: one perception frame, and a window of frames aligned by track id.

The protobuf messages are the wire format; these frozen dataclasses are what the
preprocessing computes on. Converting validates every field once, so everything downstream
may assume finite coordinates, known categories and unique track ids.
"""

from __future__ import annotations

import enum
import operator
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.proto import pb

EGO_TRACK_ID = "ego"

# The largest |x| or |y| accepted in a frame or a lane map, m. Map frames are local (a city is a
# few km across, a UTM easting under 1e6 m); beyond this the float32 model inputs lose the
# centimetres that velocities are made of, and near 1e38 they overflow to inf.
MAX_ABS_COORDINATE_M = 1e6
# The largest box length or width accepted, m (the longest road vehicles are tens of metres).
MAX_SIZE_M = 1e3


class Category(enum.IntEnum):
    """Road-user class; values equal the ``graphsim.v1.Category`` protobuf enum."""

    UNSPECIFIED = 0
    PEDESTRIAN = 1
    VEHICLE = 2
    BICYCLE = 3
    OTHER = 4


# The known categories are one contiguous range of values (UNSPECIFIED, 0, is not one of them).
_KNOWN_CATEGORY_RANGE = (int(Category.PEDESTRIAN), int(Category.OTHER))
_MAX_TIMESTAMP_NS = 2**63 - 1
_OBJECT_FIELDS = operator.attrgetter("track_id", "category", "x", "y", "yaw", "length", "width")


@dataclass(frozen=True)
class Frame:
    """One frame of tracked objects; row 0 is always the ego vehicle.

    Attributes:
        timestamp_ns: Frame time, ns.
        track_ids: (N,) unique track ids; ``track_ids[0]`` is the ego's.
        category: (N,) int8 :class:`Category` values; the ego is ``VEHICLE``.
        xy_m: (N, 2) float64 box centres in the map frame, m.
        yaw_rad: (N,) float64 heading, rad counter-clockwise from +x.
        size_m: (N, 2) float64 [length, width], m.
    """

    timestamp_ns: int
    track_ids: tuple[str, ...]
    category: np.ndarray
    xy_m: np.ndarray
    yaw_rad: np.ndarray
    size_m: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.track_ids)
        if n < 1:
            raise GraphsimInputError("frame has no ego row")
        for name, shape in (
            ("category", (n,)),
            ("xy_m", (n, 2)),
            ("yaw_rad", (n,)),
            ("size_m", (n, 2)),
        ):
            if getattr(self, name).shape != shape:
                raise GraphsimInputError(
                    f"frame {self.timestamp_ns}: field '{name}' has shape {getattr(self, name).shape}, expected {shape}"
                )

    @property
    def num_objects(self) -> int:
        """Number of rows including the ego."""
        return len(self.track_ids)


@dataclass(frozen=True, eq=False)
class FrameFields:
    """One frame's fields as decoded, not yet validated (any wire format's decoder builds these;
    :func:`validated_frame` checks them once for all formats).

    Attributes:
        timestamp_ns: Frame time, ns.
        track_ids: (N,) track ids, the ego's first.
        category: (N,) integer category values (the ego's is ignored: it is always ``VEHICLE``).
        values: (5, N) float64 rows x, y (map frame, m), yaw (rad), length, width (m).
    """

    timestamp_ns: int
    track_ids: tuple[str, ...]
    category: Sequence[int] | np.ndarray
    values: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.track_ids)
        if n < 1:
            raise GraphsimInputError(f"frame {self.timestamp_ns}: no ego row")
        if len(self.category) != n or self.values.shape != (5, n):
            raise ValueError(
                f"FrameFields of {n} tracks with {len(self.category)} categories and values {self.values.shape}"
            )

    @property
    def num_objects(self) -> int:
        """Number of rows, the ego excluded."""
        return len(self.track_ids) - 1


def frame_from_proto(msg: pb.TrackedObjects, max_objects: int | None = None) -> Frame:
    """Validate a ``TrackedObjects`` message and convert it to a :class:`Frame`.

    Args:
        msg: The message. The ego's category is forced to ``VEHICLE`` and its track id
            defaults to ``"ego"`` when empty.
        max_objects: Refuse frames with more objects than this (``None``: no cap).

    Raises:
        GraphsimInputError: As :func:`validated_frame`, and for too many objects or a missing ego.
    """
    timestamp_ns = int(msg.timestamp_ns)
    objects = msg.objects
    if max_objects is not None and len(objects) > max_objects:
        raise GraphsimInputError(
            f"frame {timestamp_ns}: {len(objects)} objects exceed the cap of {max_objects} (field 'objects')"
        )
    return validated_frame(fields_of_proto(msg))


def fields_of_proto(msg: pb.TrackedObjects) -> FrameFields:
    """The :class:`FrameFields` of a ``TrackedObjects`` message (ego track id ``"ego"`` when empty).

    Raises:
        GraphsimInputError: The message has no ego, or a timestamp beyond int64.
    """
    timestamp_ns = int(msg.timestamp_ns)
    if timestamp_ns > _MAX_TIMESTAMP_NS:
        # Everything downstream keeps times in int64 arrays (the wire type is uint64).
        raise GraphsimInputError(f"frame {timestamp_ns}: field 'timestamp_ns' exceeds {_MAX_TIMESTAMP_NS}")
    if not msg.HasField("ego"):
        raise GraphsimInputError(f"frame {timestamp_ns}: field 'ego' is missing")
    objects = msg.objects
    e = msg.ego
    n = len(objects) + 1
    # One pass over the objects reads every field (attribute access dominates the cost).
    fields = list(zip(*map(_OBJECT_FIELDS, objects), strict=True)) if n > 1 else [()] * 7
    values = np.empty((5, n), dtype=np.float64)  # x, y, yaw, length, width
    values[:, 0] = (e.x, e.y, e.yaw, e.length, e.width)
    values[:, 1:] = fields[2:]
    return FrameFields(timestamp_ns, (e.track_id or EGO_TRACK_ID, *fields[0]), (Category.VEHICLE, *fields[1]), values)


def validated_frame(fields: FrameFields) -> Frame:
    """The :class:`Frame` of ``fields`` once every field is checked.

    Raises:
        GraphsimInputError: Naming the frame, track and field for non-finite coordinates,
            coordinates beyond :data:`MAX_ABS_COORDINATE_M` or sizes beyond :data:`MAX_SIZE_M`,
            negative sizes, unknown or unspecified categories (the ego's excepted), duplicate track
            ids, or a timestamp outside int64's non-negative range.
    """
    timestamp_ns = fields.timestamp_ns
    if not 0 <= timestamp_ns <= _MAX_TIMESTAMP_NS:
        raise GraphsimInputError(f"frame {timestamp_ns}: field 'timestamp_ns' is outside [0, {_MAX_TIMESTAMP_NS}]")
    track_ids, values = fields.track_ids, fields.values
    n = len(track_ids)
    category = np.asarray(fields.category, dtype=np.int64)
    low, high = _KNOWN_CATEGORY_RANGE
    known = (category[1:] >= low) & (category[1:] <= high)
    if not known.all():
        bad = int(np.flatnonzero(~known)[0]) + 1
        raise GraphsimInputError(
            f"frame {timestamp_ns}: track '{track_ids[bad]}' has unknown field 'category' ({category[bad]})"
        )
    finite = np.isfinite(values)
    if not finite.all():
        bad_row, bad_col = np.argwhere(~finite.T)[0]
        field = ("x", "y", "yaw", "length", "width")[bad_col]
        raise GraphsimInputError(f"frame {timestamp_ns}: track '{track_ids[bad_row]}' has non-finite field '{field}'")
    negative = values[3:5] < 0
    if negative.any():
        bad_row = int(np.flatnonzero(negative.any(axis=0))[0])
        raise GraphsimInputError(
            f"frame {timestamp_ns}: track '{track_ids[bad_row]}' has a negative 'length' or 'width'"
        )
    too_far = np.abs(values[0:2]) > MAX_ABS_COORDINATE_M
    too_big = values[3:5] > MAX_SIZE_M
    if too_far.any() or too_big.any():
        out_of_range = np.concatenate([too_far, np.zeros_like(too_far[:1]), too_big])  # rows x, y, yaw, length, width
        bad_row, bad_col = np.argwhere(out_of_range.T)[0]
        field = ("x", "y", "yaw", "length", "width")[bad_col]
        bound = MAX_ABS_COORDINATE_M if bad_col < 2 else MAX_SIZE_M
        raise GraphsimInputError(
            f"frame {timestamp_ns}: track '{track_ids[bad_row]}' field '{field}' = {values[bad_col, bad_row]:g} "
            f"is beyond the bound of {bound:g} m"
        )
    if len(set(track_ids)) != n:
        seen: set[str] = set()
        dup = next(t for t in track_ids if t in seen or seen.add(t))
        raise GraphsimInputError(f"frame {timestamp_ns}: duplicate field 'track_id' '{dup}'")
    category = category.astype(np.int8)
    category[0] = Category.VEHICLE
    rows = values.T
    return Frame(
        timestamp_ns=timestamp_ns,
        track_ids=track_ids,
        category=category,
        xy_m=np.ascontiguousarray(rows[:, 0:2]),
        yaw_rad=values[2].copy(),
        size_m=np.ascontiguousarray(rows[:, 3:5]),
    )


@dataclass(frozen=True)
class Window:
    """T consecutive frames aligned on the union of their track ids; column 0 is the ego.

    Attributes:
        timestamps_ns: (T,) int64 strictly increasing frame times, ns.
        track_ids: (U,) unique ids over the window, ego first, then in first-seen order.
        category: (U,) int8 :class:`Category` of each track (its latest value).
        present: (T, U) bool, whether the track is observed in frame t.
        xy_m: (T, U, 2) float64 positions, m; 0 where absent.
        yaw_rad: (T, U) float64 heading, rad; 0 where absent.
        size_m: (T, U, 2) float64 [length, width], m; 0 where absent.
    """

    timestamps_ns: np.ndarray
    track_ids: tuple[str, ...]
    category: np.ndarray
    present: np.ndarray
    xy_m: np.ndarray
    yaw_rad: np.ndarray
    size_m: np.ndarray

    def __post_init__(self) -> None:
        t = self.timestamps_ns.shape[0]
        u = len(self.track_ids)
        if self.present.shape != (t, u) or self.xy_m.shape != (t, u, 2):
            raise GraphsimInputError(f"window arrays disagree with (T, U) = ({t}, {u})")
        if t > 1 and not (np.diff(self.timestamps_ns) > 0).all():
            raise GraphsimInputError(
                f"window field 'timestamp_ns' is not strictly increasing: {self.timestamps_ns.tolist()}"
            )

    @property
    def num_frames(self) -> int:
        """T."""
        return int(self.timestamps_ns.shape[0])


def window_from_frames(frames: Sequence[Frame], min_frames: int = 1) -> Window:
    """Align frames on the union of their track ids.

    Args:
        frames: Frames in time order; all must have the same ego track id.
        min_frames: Refuse shorter windows.

    Raises:
        GraphsimInputError: Too few frames, non-increasing timestamps, an ego id that changes.
    """
    if len(frames) < min_frames:
        raise GraphsimInputError(f"window has {len(frames)} frames, needs at least {min_frames}")
    timestamps = np.array([f.timestamp_ns for f in frames], dtype=np.int64)
    if len(frames) > 1 and not (np.diff(timestamps) > 0).all():
        raise GraphsimInputError(f"window field 'timestamp_ns' is not strictly increasing: {timestamps.tolist()}")
    ego_id = frames[0].track_ids[0]
    for f in frames:
        if f.track_ids[0] != ego_id:
            raise GraphsimInputError(f"frame {f.timestamp_ns}: ego track id '{f.track_ids[0]}' differs from '{ego_id}'")
    # All rows of all frames at once: ids in first-seen order (the ego's first), rows in time order.
    row_ids = [tid for f in frames for tid in f.track_ids]
    column = {tid: i for i, tid in enumerate(dict.fromkeys(row_ids))}
    cols = np.fromiter(map(column.__getitem__, row_ids), dtype=np.int64, count=len(row_ids))
    t, u = len(frames), len(column)
    flat = np.repeat(np.arange(0, t * u, u), [f.num_objects for f in frames]) + cols  # (frame, column) cell
    present = np.zeros(t * u, dtype=bool)
    present[flat] = True
    xy = np.zeros((t * u, 2))
    xy[flat] = np.concatenate([f.xy_m for f in frames])
    yaw = np.zeros(t * u)
    yaw[flat] = np.concatenate([f.yaw_rad for f in frames])
    size = np.zeros((t * u, 2))
    size[flat] = np.concatenate([f.size_m for f in frames])
    # Each track's latest category (a repeated fancy-index assignment has no defined winner).
    latest = np.zeros(u, dtype=np.int64)
    np.maximum.at(latest, cols, np.arange(cols.size))
    category = np.concatenate([f.category for f in frames])[latest]
    return Window(
        timestamps_ns=timestamps,
        track_ids=tuple(column),
        category=category,
        present=present.reshape(t, u),
        xy_m=xy.reshape(t, u, 2),
        yaw_rad=yaw.reshape(t, u),
        size_m=size.reshape(t, u, 2),
    )
