"""One converted log as arrays: the ego trajectory and every object box, before it becomes mcap.

Both converters produce a :class:`LogTracks`; writing, labelling and counting work on it, so
nuScenes and Argoverse 2 logs follow exactly the same path to disk.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.tracks import EGO_TRACK_ID, Category
from graphsim.runtime.proto import pb


@dataclass(frozen=True)
class EgoTrajectory:
    """The ego vehicle's box per frame, map frame.

    Attributes:
        timestamps_ns: (F,) int64 strictly increasing frame times, ns.
        xyz_m: (F, 3) float64 box centre, m.
        yaw_rad: (F,) float64 heading, rad counter-clockwise from +x.
        size_m: (3,) float64 [length, width, height], m.
    """

    timestamps_ns: np.ndarray
    xyz_m: np.ndarray
    yaw_rad: np.ndarray
    size_m: np.ndarray

    def __post_init__(self) -> None:
        f = self.timestamps_ns.shape[0]
        if f < 1:
            raise GraphsimInputError("ego trajectory has no frames")
        if self.xyz_m.shape != (f, 3) or self.yaw_rad.shape != (f,) or self.size_m.shape != (3,):
            raise GraphsimInputError(f"ego trajectory arrays disagree with F = {f}")
        if f > 1 and not (np.diff(self.timestamps_ns) > 0).all():
            bad = int(np.argmin(np.diff(self.timestamps_ns) > 0)) + 1
            raise GraphsimInputError(
                f"frame {bad}: timestamp {int(self.timestamps_ns[bad])} ns is not after "
                f"{int(self.timestamps_ns[bad - 1])} ns"
            )

    @property
    def num_frames(self) -> int:
        """F."""
        return int(self.timestamps_ns.shape[0])


@dataclass(frozen=True)
class ObjectBoxes:
    """Every object box of a log in long format (one row per object and frame).

    Attributes:
        track_ids: (K,) unique track ids.
        track_category: (K,) int8 :class:`Category` of each track.
        frame_index: (M,) int64 frame of each box, rows sorted by (frame, track).
        track_index: (M,) int64 track of each box.
        xyz_m: (M, 3) float64 box centres in the map frame, m.
        yaw_rad: (M,) float64 headings, rad counter-clockwise from +x.
        size_m: (M, 3) float64 [length, width, height], m.
    """

    track_ids: tuple[str, ...]
    track_category: np.ndarray
    frame_index: np.ndarray
    track_index: np.ndarray
    xyz_m: np.ndarray
    yaw_rad: np.ndarray
    size_m: np.ndarray

    def __post_init__(self) -> None:
        k, m = len(self.track_ids), self.frame_index.shape[0]
        if len(set(self.track_ids)) != k or EGO_TRACK_ID in self.track_ids:
            raise GraphsimInputError("object track ids must be unique and differ from the ego's")
        if self.track_category.shape != (k,):
            raise GraphsimInputError(f"track_category has shape {self.track_category.shape}, expected ({k},)")
        for name, shape in (("track_index", (m,)), ("xyz_m", (m, 3)), ("yaw_rad", (m,)), ("size_m", (m, 3))):
            if getattr(self, name).shape != shape:
                raise GraphsimInputError(f"object boxes field '{name}' has shape {getattr(self, name).shape}")
        if m and (self.track_index.min() < 0 or self.track_index.max() >= k):
            raise GraphsimInputError("object boxes reference a track outside track_ids")
        key = self.frame_index * max(k, 1) + self.track_index
        if m > 1 and not (np.diff(key) > 0).all():
            raise GraphsimInputError("object boxes must be sorted by (frame, track) without duplicates")
        values = np.column_stack([self.xyz_m, self.yaw_rad, self.size_m])
        if not np.isfinite(values).all():
            row = int(np.argwhere(~np.isfinite(values))[0][0])
            raise GraphsimInputError(
                f"track '{self.track_ids[self.track_index[row]]}' frame {int(self.frame_index[row])}: non-finite box"
            )


@dataclass(frozen=True)
class LogTracks:
    """A converted log: ego trajectory plus object boxes on the same frames."""

    ego: EgoTrajectory
    objects: ObjectBoxes

    def __post_init__(self) -> None:
        fi = self.objects.frame_index
        if fi.shape[0] and (fi.min() < 0 or fi.max() >= self.ego.num_frames):
            raise GraphsimInputError("object boxes reference a frame outside the ego trajectory")

    def pedestrians(self) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
        """The pedestrian tracks as dense arrays.

        Returns:
            ids: (P,) pedestrian track ids in track order.
            present: (P, F) bool, observed in frame f.
            xy_m: (P, F, 2) float64 positions, m; 0 where absent.
        """
        obj = self.objects
        ped_tracks = np.flatnonzero(obj.track_category == Category.PEDESTRIAN)
        row_of = np.full(len(obj.track_ids), -1, dtype=np.int64)
        row_of[ped_tracks] = np.arange(ped_tracks.size)
        f = self.ego.num_frames
        present = np.zeros((ped_tracks.size, f), dtype=bool)
        xy = np.zeros((ped_tracks.size, f, 2))
        rows = row_of[obj.track_index]
        sel = rows >= 0
        present[rows[sel], obj.frame_index[sel]] = True
        xy[rows[sel], obj.frame_index[sel]] = obj.xyz_m[sel, :2]
        return tuple(obj.track_ids[i] for i in ped_tracks), present, xy

    def frames(self, frame_id: str) -> Iterator[pb.TrackedObjects]:
        """The log's ``TrackedObjects`` messages, one per frame, in time order."""
        ego, obj = self.ego, self.objects
        bounds = np.searchsorted(obj.frame_index, np.arange(ego.num_frames + 1))
        for f in range(ego.num_frames):
            msg = pb.TrackedObjects(timestamp_ns=int(ego.timestamps_ns[f]), frame_id=frame_id)
            e = msg.ego
            e.track_id = EGO_TRACK_ID
            e.category = pb.VEHICLE
            e.x, e.y, e.z = (float(v) for v in ego.xyz_m[f])
            e.yaw = float(ego.yaw_rad[f])
            e.length, e.width, e.height = (float(v) for v in ego.size_m)
            for r in range(bounds[f], bounds[f + 1]):
                o = msg.objects.add()
                k = int(obj.track_index[r])
                o.track_id = obj.track_ids[k]
                o.category = int(obj.track_category[k])
                o.x, o.y, o.z = (float(v) for v in obj.xyz_m[r])
                o.yaw = float(obj.yaw_rad[r])
                o.length, o.width, o.height = (float(v) for v in obj.size_m[r])
            yield msg


# one track's (frames (Q,) int64, xyz_m (Q, 3), yaw_rad (Q,), size_m (Q, 3) [length, width, height])
TrackPart = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def stack_tracks(track_ids: list[str], categories: list[int], parts: list[TrackPart]) -> ObjectBoxes:
    """Long-format boxes sorted by (frame, track) from per-track arrays."""
    if not parts:
        return ObjectBoxes(
            track_ids=(),
            track_category=np.zeros(0, dtype=np.int8),
            frame_index=np.zeros(0, dtype=np.int64),
            track_index=np.zeros(0, dtype=np.int64),
            xyz_m=np.zeros((0, 3)),
            yaw_rad=np.zeros(0),
            size_m=np.zeros((0, 3)),
        )
    frame = np.concatenate([p[0] for p in parts])
    track = np.concatenate([np.full(p[0].size, k, dtype=np.int64) for k, p in enumerate(parts)])
    order = np.lexsort((track, frame))
    return ObjectBoxes(
        track_ids=tuple(track_ids),
        track_category=np.array(categories, dtype=np.int8),
        frame_index=frame[order],
        track_index=track[order],
        xyz_m=np.concatenate([p[1] for p in parts])[order],
        yaw_rad=np.concatenate([p[2] for p in parts])[order],
        size_m=np.concatenate([p[3] for p in parts])[order],
    )
