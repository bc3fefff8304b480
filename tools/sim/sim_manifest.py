"""``manifest.json`` of a simulated dataset: files, seeds, per-log counts, split, generator version.

Written with sorted keys and no wall-clock values, so the same arguments give the same bytes.
What is simulation's own lives here: scene records, layout families, SUMO provenance and the
choice of split unit (scene, held-out family or log). The split rule, per-log counts and their
totals, output-folder checks and the atomic write are shared with the converters
(:mod:`graphsim.runtime.io.dataset_manifest`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from graphsim.runtime import __version__
from graphsim.runtime.common.configio import to_dict
from graphsim.runtime.io.dataset_manifest import (
    COUNT_KEYS,
    family_split,
    group_splits,
    positive_window_rate,
    split_files,
    split_of_file,
    summed_counts,
)
from graphsim.runtime.preprocessing.protocol import ProtocolConfig
from graphsim.tools.sim.runner import RunResult, load_libsumo

LOG_SUBDIR = "logs"
# 2: "pedestrians" counts every pedestrian track, "labelled_pedestrians" the labelled ones (as the converters)
MANIFEST_FORMAT = "graphsim-sim-manifest/2"
# per-scene run counts, summed into the manifest's totals beside the per-log COUNT_KEYS
RUN_KEYS = ("collisions", "teleports", "discarded_short_logs")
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


def _scene_item(sc: SceneRecord) -> dict[str, Any]:
    """The manifest entry of one scene, its logs' files relative to the dataset folder."""
    logs = []
    for log in sc.result.logs:
        item = asdict(log)
        item["file"] = f"{sc.log_subdir}/{log.file}" if sc.log_subdir else log.file
        logs.append(item)
    return {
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


def _totals(scenes: list[SceneRecord], scene_items: list[dict[str, Any]]) -> dict[str, Any]:
    """The run's totals: logs, per-log counts, run counts, positive-window rate, summed map geometry."""
    totals: dict[str, Any] = summed_counts([log for item in scene_items for log in item["logs"]])
    totals["logs"] = sum(len(item["logs"]) for item in scene_items)
    totals.update(summed_counts(scene_items, RUN_KEYS))
    totals["positive_window_rate"] = positive_window_rate(totals)
    geometry: dict[str, int] = {}
    for sc in scenes:
        for key, value in (sc.map_geometry or {}).items():
            geometry[key] = geometry.get(key, 0) + value
    totals["map_geometry"] = dict(sorted(geometry.items()))
    return totals


def _splits(
    scenes: list[SceneRecord],
    scene_items: list[dict[str, Any]],
    config: Any,
    test_family: str,
    log_split: tuple[float, float, float] | None,
) -> dict[str, list[str]]:
    """The files of each split (by log, by held-out family or by scene); writes each entry's split."""
    groups = [[log["file"] for log in item["logs"]] for item in scene_items]
    if log_split is not None:
        splits = split_files([f for files in groups for f in files], log_split)
    else:
        if test_family:
            split_of_scene = family_split([sc.layout["family"] for sc in scenes], test_family, config.split)
            for item, ss in zip(scene_items, split_of_scene, strict=True):
                item["split"] = ss
        else:
            split_of_scene = [sc.split for sc in scenes]
        splits = group_splits(groups, split_of_scene)
    split_of = split_of_file(splits)
    for item in scene_items:
        for log in item["logs"]:
            log["split"] = split_of[log["file"]]
    return splits


def _family_totals(scenes: list[SceneRecord], scene_items: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Scene, log and per-log counts and the positive-window rate per layout family (scenes without one left out)."""
    by_family: dict[str, dict[str, Any]] = {}
    for sc, item in zip(scenes, scene_items, strict=True):
        if sc.layout is None:
            continue
        fam = by_family.setdefault(sc.layout["family"], dict.fromkeys(("scenes", "logs", *COUNT_KEYS), 0))
        fam["scenes"] += 1
        fam["logs"] += len(item["logs"])
        for key, value in summed_counts(item["logs"]).items():
            fam[key] += value
    for fam in by_family.values():
        fam["positive_window_rate"] = positive_window_rate(fam)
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
    scene_items = [_scene_item(sc) for sc in scenes]
    test_family = getattr(config, "test_family", "")
    splits = _splits(scenes, scene_items, config, test_family, log_split)
    totals = _totals(scenes, scene_items)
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
        "files": [log["file"] for item in scene_items for log in item["logs"]],
        "split_unit": "log" if log_split is not None else ("family" if test_family else "scene"),
        "test_family": test_family if log_split is None else "",
        "families": by_family,
        "splits": splits,
        "scenes": scene_items,
        "totals": totals,
    }
