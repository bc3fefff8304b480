"""``manifest.json`` of a simulated dataset: files, seeds, per-log counts, split, generator version.

Written with sorted keys and no wall-clock values, so the same arguments give the same bytes.
The split rule, window counts, output-folder checks and the atomic write are shared with the
converters (:mod:`graphsim.tools.dataset.manifest`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from graphsim.runtime import __version__
from graphsim.runtime.common.configio import to_dict
from graphsim.runtime.preprocessing.protocol import ProtocolConfig
from graphsim.tools.dataset.manifest import SPLITS, family_split, split_files
from graphsim.tools.sim.runner import RunResult, load_libsumo

LOG_SUBDIR = "logs"
# 2: "pedestrians" counts every pedestrian track, "labelled_pedestrians" the labelled ones (as the converters)
MANIFEST_FORMAT = "graphsim-sim-manifest/2"
COUNT_KEYS = (
    "frames",
    "pedestrians",
    "labelled_pedestrians",
    "crossing_pedestrians",
    "positive_windows",
    "negative_windows",
)
# bumped whenever the same arguments would produce different logs (2: layout families)
SIM_GENERATOR_VERSION = 2


@dataclass(frozen=True)
class SceneRecord:
    """One scene (or one bring-your-own scenario) of a dataset.

    Attributes:
        scene: Scene index.
        split: The scene's split, or ``None`` when its logs are split one by one (a scenario).
        seed: Master seed.
        sumo_seed: SUMO's seed of the scene.
        result: What the run wrote.
        log_subdir: Folder of its logs, relative to the dataset folder.
        layout: ``{"family": name, "params": {...}}`` of a generated scene (``None``: a scenario).
        map_geometry: Degenerate map geometry the export dropped / repaired
            (:class:`~graphsim.tools.sim.mapexport.MapGeometryCounts`).
    """

    scene: int
    split: str | None
    seed: int
    sumo_seed: int
    result: RunResult
    log_subdir: str
    layout: dict[str, Any] | None = None
    map_geometry: dict[str, int] | None = None


def sumo_version() -> str:
    """The libsumo version string (e.g. ``"SUMO 1.28.0"``)."""
    return str(load_libsumo().getVersion()[1])


def _scene_items(
    scenes: list[SceneRecord],
) -> tuple[list[dict[str, Any]], dict[str, Any], dict[str, int], list[str], dict[str, str]]:
    """Per-scene manifest entries and the run's totals.

    Returns:
        (scene entries, totals, summed map geometry, log files in order, scene split of each file
        whose scene has one).
    """
    scene_items = []
    totals = dict.fromkeys(
        ("logs", "frames", "pedestrians", "labelled_pedestrians", "crossing_pedestrians", "positive_windows",
         "negative_windows",
         "collisions", "teleports", "discarded_short_logs"), 0,
    )  # fmt: skip
    geometry: dict[str, int] = {}
    files: list[str] = []
    by_file: dict[str, str] = {}
    for sc in scenes:
        logs = []
        for log in sc.result.logs:
            item = asdict(log)
            item["file"] = f"{sc.log_subdir}/{log.file}" if sc.log_subdir else log.file
            logs.append(item)
            files.append(item["file"])
            if sc.split is not None:
                by_file[item["file"]] = sc.split
            for key in COUNT_KEYS:
                totals[key] += item[key]
        totals["logs"] += len(logs)
        totals["collisions"] += sc.result.collisions
        totals["teleports"] += sc.result.teleports
        totals["discarded_short_logs"] += sc.result.discarded_short_logs
        for key, value in (sc.map_geometry or {}).items():
            geometry[key] = geometry.get(key, 0) + value
        scene_items.append(
            {
                "scene": sc.scene,
                "split": sc.split,
                "seed": sc.seed,
                "sumo_seed": sc.sumo_seed,
                "collisions": sc.result.collisions,
                "teleports": sc.result.teleports,
                "discarded_short_logs": sc.result.discarded_short_logs,
                "logs": logs,
                **({"layout": sc.layout} if sc.layout is not None else {}),
                **({"map_geometry": sc.map_geometry} if sc.map_geometry is not None else {}),
            }
        )
    return scene_items, totals, geometry, files, by_file


def _splits(
    scenes: list[SceneRecord],
    scene_items: list[dict[str, Any]],
    files: list[str],
    by_file: dict[str, str],
    config: Any,
    test_family: str,
    log_split: tuple[float, float, float] | None,
) -> dict[str, list[str]]:
    """The files of each split (by log, by held-out family or by scene); writes each entry's split."""
    if log_split is not None:
        splits = split_files(files, log_split)
    elif test_family:
        split_of_scene = family_split([sc.layout["family"] for sc in scenes], test_family, config.split)
        splits = {
            s: [log["file"] for item, ss in zip(scene_items, split_of_scene, strict=True) if ss == s
                for log in item["logs"]]
            for s in SPLITS
        }  # fmt: skip
        for item, ss in zip(scene_items, split_of_scene, strict=True):
            item["split"] = ss
    else:
        splits = {s: [f for f in files if by_file[f] == s] for s in SPLITS}
    split_of = {f: s for s, names in splits.items() for f in names}
    for item in scene_items:
        for log in item["logs"]:
            log["split"] = split_of[log["file"]]
    return splits


def _family_totals(scenes: list[SceneRecord], scene_items: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Scene, log and window counts per layout family (scenes without a layout left out)."""
    by_family: dict[str, dict[str, Any]] = {}
    for sc, item in zip(scenes, scene_items, strict=True):
        if sc.layout is None:
            continue
        fam = by_family.setdefault(sc.layout["family"], dict.fromkeys(("scenes", "logs", *COUNT_KEYS), 0))
        fam["scenes"] += 1
        fam["logs"] += len(item["logs"])
        for log in item["logs"]:
            for key in COUNT_KEYS:
                fam[key] += log[key]
    for fam in by_family.values():
        w = fam["positive_windows"] + fam["negative_windows"]
        fam["positive_window_rate"] = round(fam["positive_windows"] / w, 4) if w else 0.0
    return by_family


def build_manifest(
    scenes: list[SceneRecord],
    config: Any,
    protocol: ProtocolConfig,
    overrides: list[str] | None = None,
    log_split: tuple[float, float, float] | None = None,
) -> dict[str, Any]:
    """The manifest as plain JSON values (see ``docs/data.md`` for the fields).

    Args:
        scenes: The dataset's scenes.
        config: The run's :class:`~graphsim.tools.sim.config.SimConfig`.
        protocol: The protocol of the window counts.
        overrides: Scenario settings recording changed (sentences).
        log_split: Split the logs one by one with these (train, val, test) shares, in file
            order, instead of by scene (a bring-your-own scenario is a single scene).
    """
    scene_items, totals, geometry, files, by_file = _scene_items(scenes)
    test_family = getattr(config, "test_family", "")
    splits = _splits(scenes, scene_items, files, by_file, config, test_family, log_split)
    windows = totals["positive_windows"] + totals["negative_windows"]
    totals["positive_window_rate"] = round(totals["positive_windows"] / windows, 4) if windows else 0.0
    totals["map_geometry"] = dict(sorted(geometry.items()))
    by_family = _family_totals(scenes, scene_items)
    return {
        "format": MANIFEST_FORMAT,
        "generator": {
            "name": "graphsim sim",
            "graphsim_version": __version__,
            "sim_generator_version": SIM_GENERATOR_VERSION,
            "sumo_version": sumo_version(),
        },
        "config": to_dict(config),
        "protocol": to_dict(protocol),
        "overrides": list(overrides or []),
        "files": files,
        "split_unit": "log" if log_split is not None else ("family" if test_family else "scene"),
        "test_family": test_family if log_split is None else "",
        "families": by_family,
        "splits": splits,
        "scenes": scene_items,
        "totals": totals,
    }
