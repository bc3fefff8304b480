"""Dataset folder -> output folder of labelled logs plus ``manifest.json`` (what the CLI runs).

Inputs are read and validated (tables, maps, label file) before the first log is written;
an output folder that already holds a dataset is refused unless ``overwrite``; a failure later
removes what this run wrote, and the manifest comes last.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from graphsim.runtime.common.configio import to_dict
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.dataset_manifest import check_split_fractions, prepare_output_dir, write_manifest
from graphsim.runtime.lanes import LaneIndex
from graphsim.runtime.preprocessing.protocol import ProtocolConfig
from graphsim.runtime.proto import pb
from graphsim.tools.convert.av2 import Av2Config, find_logs, log_tracks
from graphsim.tools.convert.av2_map import find_map_file, read_av2_map
from graphsim.tools.convert.convert_manifest import CONVERTER_VERSION, build_manifest
from graphsim.tools.convert.labelfile import FileLabel, apply_file_labels, read_label_file
from graphsim.tools.convert.logdata import LogTracks
from graphsim.tools.convert.nuscenes import NuScenesConfig, index_scenes, scene_tracks
from graphsim.tools.convert.nuscenes_map import lane_map_from_expansion, read_map_expansion
from graphsim.tools.convert.nuscenes_tables import load_tables
from graphsim.tools.convert.output import ConvertedLog, SourceLog, convert_all
from graphsim.tools.dataset.labeling import LabelConfig, derive_labels

# train / val / test shares of the logs in the manifest's "splits" (the simulator's default)
DEFAULT_SPLIT = (0.7, 0.15, 0.15)
T = TypeVar("T")


def label_log(tracks: LogTracks, lane_map: pb.LaneMap, config: LabelConfig) -> list[pb.PedestrianLabel]:
    """Derived labels of every pedestrian of a log."""
    ids, present, xy = tracks.pedestrians()
    ego = tracks.ego
    lanes = LaneIndex.from_proto(lane_map)
    return derive_labels(
        ego.timestamps_ns, ego.xyz_m[:, :2], ego.yaw_rad, float(ego.size_m[0]), ids, present, xy, lanes, config
    )


def _labels(
    tracks: LogTracks, lane_map: pb.LaneMap, config: LabelConfig, file_labels: dict[str, FileLabel] | None
) -> pb.CrossingLabels:
    derived = label_log(tracks, lane_map, config)
    if file_labels is None:
        return pb.CrossingLabels(pedestrians=derived)
    ped_ids = tracks.pedestrians()[0]
    return pb.CrossingLabels(pedestrians=apply_file_labels(ped_ids, derived, file_labels, tracks.ego.timestamps_ns))


@dataclass(frozen=True)
class ConvertOutput:
    """Where and how every converter writes: the output folder, labels, counts and splits.

    Attributes:
        out_dir: Folder of the ``.mcap`` logs and ``manifest.json``.
        label_config: The label derivation's parameters.
        protocol: Window protocol of the manifest's counts.
        split_fractions: (train, val, test) shares of whole logs, assigned in file-name order.
        progress: Show a progress bar.
        overwrite: Replace a dataset already in ``out_dir`` instead of refusing.

    Raises:
        GraphsimInputError: The split fractions are not three shares >= 0 summing to 1 (checked
            here, before any input is read).
    """

    out_dir: Path
    label_config: LabelConfig
    protocol: ProtocolConfig
    split_fractions: tuple[float, float, float] = DEFAULT_SPLIT
    progress: bool = True
    overwrite: bool = False

    def __post_init__(self) -> None:
        check_split_fractions(self.split_fractions)


def _run_conversion(
    dataset: str,
    src: Path,
    items: Sequence[T],
    read_one: Callable[[T], SourceLog],
    output: ConvertOutput,
    *,
    desc: str,
    source_options: dict[str, Any],
    file_labels: dict[str, FileLabel] | None = None,
    label_source: str = "derived",
) -> dict[str, Any]:
    """What every converter does once its inputs are read and checked: label, write, manifest.

    Args:
        dataset: Converter name in the manifest and log metadata (``"nuscenes"``, ``"av2"``).
        src: The source path given on the command line.
        items: What ``read_one`` converts, one log each, in output order.
        read_one: The converter's own part: one item -> its tracks and map.
        output: Output folder, labels, protocol and splits.
        desc: Progress bar label.
        source_options: The converter's own manifest options (its config, table version, ...).
        file_labels: Labels of a label file that override derived ones (``None``: derived only).
        label_source: ``"derived"`` or the label file's path, for the logs and the manifest.

    Returns:
        The manifest (also written to ``output.out_dir``, last).

    Raises:
        GraphsimInputError: ``out_dir`` already holds a dataset and ``overwrite`` is false, or an
            item fails to convert (the logs this run wrote are removed).
    """

    def one(item: T) -> ConvertedLog:
        log = read_one(item)
        labels = _labels(log.tracks, log.lane_map, output.label_config, file_labels)
        return ConvertedLog(log.name, log.source, log.tracks, log.lane_map, labels, label_source)

    out_dir = output.out_dir
    prepare_output_dir(out_dir, out_dir, output.overwrite)
    logs = convert_all(items, one, out_dir, output.protocol, _metadata(dataset), desc, output.progress)
    options = {
        **source_options,
        "labels": to_dict(output.label_config),
        "protocol": to_dict(output.protocol),
        "split_fractions": list(output.split_fractions),
    }
    manifest = build_manifest(dataset, str(src), options, logs, output.split_fractions)
    write_manifest(out_dir, manifest)
    return manifest


def find_version_dir(src: Path, version: str | None) -> Path:
    """``src/<version>``, or the only ``v1.0-*`` folder of ``src`` when no version is given."""
    if version is not None:
        return src / version
    candidates = sorted(p for p in src.glob("v1.0-*") if p.is_dir()) if src.is_dir() else []
    if len(candidates) != 1:
        raise GraphsimInputError(
            f"{src}: expected one v1.0-* table folder, found {[p.name for p in candidates]}; pass --version"
        )
    return candidates[0]


def _metadata(dataset: str) -> dict[str, str]:
    return {"generator": f"graphsim convert {dataset}", "converter_version": str(CONVERTER_VERSION)}


def convert_nuscenes(
    src: Path,
    config: NuScenesConfig,
    output: ConvertOutput,
    version: str | None = None,
    scene_names: Sequence[str] | None = None,
    label_file: Path | None = None,
) -> dict[str, Any]:
    """Convert nuScenes scenes (all, or the named ones) to ``output.out_dir``; returns the manifest.

    Raises:
        GraphsimInputError: Bad input (named file and record), or ``out_dir`` already holds a
            dataset and ``overwrite`` is false.
    """
    tables = load_tables(find_version_dir(src, version))
    scenes = sorted(tables.tables["scene"].values(), key=lambda s: s["name"])
    if scene_names:
        by_name = {s["name"]: s for s in scenes}
        unknown = [n for n in scene_names if n not in by_name]
        if unknown:
            raise GraphsimInputError(f"{tables.file('scene')}: no scene named {', '.join(unknown)}")
        scenes = [by_name[n] for n in scene_names]
    index = index_scenes(tables)
    maps: dict[str, tuple[Path, dict[str, Any]]] = {}
    for scene in scenes:
        location = tables.tables["log"][scene["log_token"]]["location"]
        if location not in maps:
            path = src / "maps" / "expansion" / f"{location}.json"
            maps[location] = (path, read_map_expansion(path))
    file_labels = read_label_file(label_file) if label_file is not None else None
    label_source = str(label_file) if label_file is not None else "derived"

    def read_one(scene: dict[str, Any]) -> SourceLog:
        tracks = scene_tracks(tables, scene, index, config)
        location = tables.tables["log"][scene["log_token"]]["location"]
        map_path, map_data = maps[location]
        xy = tracks.ego.xyz_m[:, :2]
        margin = config.map.crop_margin_m
        bbox = (xy[:, 0].min() - margin, xy[:, 1].min() - margin, xy[:, 0].max() + margin, xy[:, 1].max() + margin)
        lane_map = lane_map_from_expansion(map_data, map_path, location, config.map, bbox)
        return SourceLog(name=scene["name"], source=f"scene {scene['token']}", tracks=tracks, lane_map=lane_map)

    options = {"version": tables.root.name, "nuscenes": to_dict(config), "label_file": label_source}
    return _run_conversion(
        "nuscenes", src, scenes, read_one, output, desc="nuScenes scenes", source_options=options,
        file_labels=file_labels, label_source=label_source,
    )  # fmt: skip


def convert_av2(src: Path, config: Av2Config, output: ConvertOutput) -> dict[str, Any]:
    """Convert one Argoverse 2 log folder, or every log folder under ``src``; returns the manifest.

    Raises:
        GraphsimInputError: Bad input (named file and record), or ``out_dir`` already holds a
            dataset and ``overwrite`` is false.
    """
    log_dirs = find_logs(src)
    map_files = {d: find_map_file(d) for d in log_dirs}

    def read_one(log_dir: Path) -> SourceLog:
        tracks = log_tracks(log_dir, config)
        lane_map = read_av2_map(map_files[log_dir], config.map_resolution_m)
        return SourceLog(name=log_dir.name, source=f"log {log_dir.name}", tracks=tracks, lane_map=lane_map)

    return _run_conversion(
        "av2", src, log_dirs, read_one, output, desc="AV2 logs", source_options={"av2": to_dict(config)}
    )
