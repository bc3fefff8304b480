"""Labelled mcap logs as training input: :class:`LogData` (frames, lane map, labels of one log),
finding and reading them (:func:`discover_logs`, :func:`load_log`), the manifest's per-log splits
(:func:`read_manifest_splits`) and the stratified per-pedestrian split (:func:`split_pedestrians`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.dataset_manifest import read_splits
from graphsim.runtime.io.mcap_log import iter_tracks, read_labels, read_map
from graphsim.runtime.preprocessing.rigid import RigidMotion, move_frame, move_lane_map
from graphsim.runtime.preprocessing.tracks import Frame, frame_from_proto
from graphsim.runtime.proto import pb
from graphsim.train.data.config import Split


@dataclass(frozen=True)
class LogData:
    """One labelled log in memory.

    Attributes:
        path: The file.
        name: Its path relative to the data folder (pedestrian keys and the manifest use it).
        lane_map: Its lane map.
        labels: Pedestrian labels by track id.
        frames: Its tracks frames in time order.
    """

    path: Path
    name: str
    lane_map: pb.LaneMap
    labels: dict[str, pb.PedestrianLabel]
    frames: tuple[Frame, ...]

    @property
    def timestamps_ns(self) -> np.ndarray:
        """(F,) int64 frame times."""
        return np.fromiter((f.timestamp_ns for f in self.frames), dtype=np.int64, count=len(self.frames))

    def presence(self, track_id: str) -> np.ndarray:
        """(F,) bool, whether ``track_id`` is observed in each frame."""
        return np.fromiter((track_id in f.track_ids for f in self.frames), dtype=bool, count=len(self.frames))


def moved_log(log: LogData, motion: RigidMotion) -> LogData:
    """``log`` with its tracks and lane map moved together (labels are times: unchanged)."""
    return dataclasses.replace(
        log, lane_map=move_lane_map(log.lane_map, motion), frames=tuple(move_frame(f, motion) for f in log.frames)
    )


def discover_logs(data_dir: Path) -> list[Path]:
    """Every ``*.mcap`` under ``data_dir``, sorted by relative path.

    Raises:
        GraphsimInputError: The folder does not exist or holds no log.
    """
    if not data_dir.is_dir():
        raise GraphsimInputError(f"{data_dir}: data folder does not exist")
    logs = sorted(p for p in data_dir.rglob("*.mcap") if p.is_file())
    if not logs:
        raise GraphsimInputError(f"{data_dir}: no .mcap logs found")
    return logs


def load_log(path: Path, data_dir: Path) -> LogData:
    """Read one log's frames, lane map and labels.

    Raises:
        GraphsimInputError: The log has no lane map, no labels, or frames out of time order.
    """
    lane_map = read_map(path)
    if lane_map is None:
        raise GraphsimInputError(f"{path}: no LaneMap on the map topic; training needs labelled logs with a map")
    labels = read_labels(path)
    if labels is None:
        raise GraphsimInputError(f"{path}: no CrossingLabels on the labels topic; training needs labelled logs")
    frames = []
    for msg in iter_tracks(path):
        try:
            frames.append(frame_from_proto(msg))
        except GraphsimInputError as exc:
            raise GraphsimInputError(f"{path}: {exc}") from exc
    stamps = np.fromiter((f.timestamp_ns for f in frames), dtype=np.int64, count=len(frames))
    if len(stamps) > 1 and not (np.diff(stamps) > 0).all():
        bad = int(np.flatnonzero(np.diff(stamps) <= 0)[0]) + 1
        raise GraphsimInputError(f"{path}: tracks frame {bad} field 'timestamp_ns' is not after the previous frame")
    by_track: dict[str, pb.PedestrianLabel] = {}
    for label in labels.pedestrians:
        if label.track_id in by_track:
            raise GraphsimInputError(f"{path}: labels field 'track_id' '{label.track_id}' appears twice")
        by_track[label.track_id] = label
    return LogData(
        path=path,
        name=path.relative_to(data_dir).as_posix(),
        lane_map=lane_map,
        labels=by_track,
        frames=tuple(frames),
    )


def read_manifest_splits(data_dir: Path, test_family: str = "") -> dict[str, Split] | None:
    """Per-log splits from ``data_dir/manifest.json``, or ``None`` without a manifest.

    The manifest (written by ``graphsim sim`` and ``graphsim convert``) is read and checked by
    :func:`graphsim.runtime.io.dataset_manifest.read_splits`: its ``"splits"`` (train / val / test ->
    log paths relative to the data folder), or with ``test_family`` the split derived from its
    scenes' layout families.

    Raises:
        GraphsimInputError: The manifest is malformed, names an unknown split or lists a log twice,
            or (``test_family``) has no scene of that family.
    """
    splits = read_splits(data_dir, test_family)
    return None if splits is None else {f: Split(s) for f, s in splits.items()}


def split_pedestrians(pedestrians: Sequence[tuple[str, bool]], train_fraction: float, seed: int) -> dict[str, Split]:
    """Stratified split by pedestrian: each label class is shuffled and cut at ``train_fraction``.

    Args:
        pedestrians: (key, crossing) per pedestrian; keys must be unique.
        train_fraction: Share of each class that goes to training (rounded to the nearest count).
        seed: Shuffle seed.

    Returns:
        TRAIN or TEST per key; the crossing ratio of both parts matches the whole up to rounding.
    """
    rng = np.random.default_rng(seed)
    out: dict[str, Split] = {}
    for cls in (False, True):
        keys = sorted(k for k, c in pedestrians if c is cls)
        order = rng.permutation(len(keys))
        n_train = round(train_fraction * len(keys))
        for rank, i in enumerate(order):
            out[keys[i]] = Split.TRAIN if rank < n_train else Split.TEST
    if len(out) != len(pedestrians):
        raise GraphsimInputError("pedestrian keys must be unique")
    return out
