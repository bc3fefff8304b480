"""Writing converted logs: one mcap per scene / log, per-log counts, nothing partial left behind.

Each log goes through ``LogWriter`` (``.partial`` then rename); when any log of a run fails,
the logs this run already wrote are removed too, so a failed conversion leaves no output
that looks complete (the manifest is written last, see :mod:`graphsim.runtime.io.dataset_manifest`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from tqdm import tqdm

from graphsim.runtime.io.dataset_manifest import label_counts, removing_new_logs_on_failure
from graphsim.runtime.io.mcap_log import LogWriter
from graphsim.runtime.preprocessing.protocol import ProtocolConfig
from graphsim.runtime.proto import pb
from graphsim.tools.convert.logdata import LogTracks

T = TypeVar("T")


@dataclass(frozen=True)
class SourceLog:
    """One scene / log as a converter reads it, before labelling.

    Attributes:
        name: File stem (scene name or log id).
        source: Where it came from (scene token, log folder), for the manifest.
        tracks: Ego and object boxes.
        lane_map: The map (its ``frame_id`` is the tracks' frame).
    """

    name: str
    source: str
    tracks: LogTracks
    lane_map: pb.LaneMap


@dataclass(frozen=True)
class ConvertedLog(SourceLog):
    """One log ready to write: a :class:`SourceLog` with its labels.

    Attributes:
        labels: One label per labelled pedestrian.
        label_source: ``"derived"`` or the label file's path.
    """

    labels: pb.CrossingLabels
    label_source: str


def write_log(path: Path, log: ConvertedLog, metadata: dict[str, str]) -> None:
    """Write map (once, first), every tracks frame, then labels (once) to ``path``."""
    first_ns = int(log.tracks.ego.timestamps_ns[0])
    with LogWriter(path, metadata=metadata) as writer:
        writer.write_map(log.lane_map, first_ns)
        writer.write_labels(log.labels, first_ns)
        for frame in log.tracks.frames(log.lane_map.frame_id):
            writer.write_tracks(frame)


def log_counts(log: ConvertedLog, protocol: ProtocolConfig) -> dict[str, int]:
    """Frames, pedestrians and the protocol's window counts of one log."""
    ids, present, _ = log.tracks.pedestrians()
    row = {track_id: i for i, track_id in enumerate(ids)}
    timestamps = log.tracks.ego.timestamps_ns
    return {
        "frames": int(timestamps.size),
        "objects": len(log.tracks.objects.track_ids),
        "pedestrians": len(ids),
        **label_counts(timestamps, log.labels.pedestrians, lambda tid: present[row[tid]], protocol),
        "lanes": len(log.lane_map.lanes),
        "crosswalks": len(log.lane_map.crosswalks),
        "drivable_areas": len(log.lane_map.drivable_areas),
    }


def convert_all(
    items: Sequence[T],
    convert_one: Callable[[T], ConvertedLog],
    out_dir: Path,
    protocol: ProtocolConfig,
    metadata: dict[str, str],
    desc: str,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Convert and write every item, with a progress bar; all or nothing.

    Returns:
        Per-log manifest entries (file, source, label source, counts), in item order.
    """
    entries: list[dict[str, Any]] = []
    with removing_new_logs_on_failure(out_dir):
        for item in tqdm(items, desc=desc, unit="log", disable=not progress):
            log = convert_one(item)
            path = out_dir / f"{log.name}.mcap"
            write_log(path, log, {**metadata, "source": log.source, "labels": log.label_source})
            entries.append(
                {"file": path.name, "source": log.source, "labels": log.label_source, **log_counts(log, protocol)}
            )
    return entries
