"""``manifest.json`` of a simulated dataset: files, seeds, per-log counts, split, generator version.

Written with sorted keys and no wall-clock values, so the same arguments give the same bytes.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from graphsim.runtime import __version__
from graphsim.runtime.configio import to_dict
from graphsim.runtime.errors import GraphsimInputError
from graphsim.runtime.protocol import ProtocolConfig
from graphsim.tools.sim.runner import RunResult, load_libsumo

MANIFEST_NAME = "manifest.json"
LOG_SUBDIR = "logs"
MANIFEST_FORMAT = "graphsim-sim-manifest/1"
# bumped whenever the same arguments would produce different logs
SIM_GENERATOR_VERSION = 1
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class SceneRecord:
    """One scene (or one bring-your-own scenario) of a dataset."""

    scene: int
    split: str
    seed: int
    sumo_seed: int
    result: RunResult
    log_subdir: str


def split_of_scene(index: int, scenes: int, fractions: tuple[float, float, float]) -> str:
    """Fixed split by scene index: the first scenes train, then val, then test.

    With three or more scenes val and test get at least one scene each.
    """
    n_test = round(fractions[2] * scenes)
    n_val = round(fractions[1] * scenes)
    if scenes >= 3:
        n_test, n_val = max(n_test, 1), max(n_val, 1)
    n_train = scenes - n_val - n_test
    if index < n_train:
        return "train"
    return "val" if index < n_train + n_val else "test"


def sumo_version() -> str:
    """The libsumo version string (e.g. ``"SUMO 1.28.0"``)."""
    return str(load_libsumo().getVersion()[1])


def build_manifest(
    scenes: list[SceneRecord], config: Any, protocol: ProtocolConfig, overrides: list[str] | None = None
) -> dict[str, Any]:
    """The manifest as plain JSON values (see ``docs/data.md`` for the fields)."""
    scene_items = []
    totals = dict.fromkeys(
        ("logs", "frames", "pedestrians", "crossing_pedestrians", "positive_windows", "negative_windows",
         "collisions", "teleports", "discarded_short_logs"), 0,
    )  # fmt: skip
    split_files: dict[str, list[str]] = {s: [] for s in SPLITS}
    for sc in scenes:
        logs = []
        for log in sc.result.logs:
            item = asdict(log)
            item["file"] = f"{sc.log_subdir}/{log.file}" if sc.log_subdir else log.file
            logs.append(item)
            split_files[sc.split].append(item["file"])
            for key in ("frames", "pedestrians", "crossing_pedestrians", "positive_windows", "negative_windows"):
                totals[key] += item[key]
        totals["logs"] += len(logs)
        totals["collisions"] += sc.result.collisions
        totals["teleports"] += sc.result.teleports
        totals["discarded_short_logs"] += sc.result.discarded_short_logs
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
            }
        )
    windows = totals["positive_windows"] + totals["negative_windows"]
    totals["positive_window_rate"] = round(totals["positive_windows"] / windows, 4) if windows else 0.0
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
        "splits": split_files,
        "scenes": scene_items,
        "totals": totals,
    }


def prepare_output_dir(out_dir: Path, log_subdir: str, overwrite: bool) -> None:
    """Make sure a dataset directory holds nothing a new run would leave stale.

    Raises:
        GraphsimInputError: It already holds a manifest or logs and ``overwrite`` is false.
    """
    logs = out_dir / log_subdir
    existing = sorted(logs.glob("*.mcap")) if logs.is_dir() else []
    manifest = out_dir / MANIFEST_NAME
    if not (existing or manifest.exists()):
        return
    if not overwrite:
        held = f"{len(existing)} logs" + (", manifest.json" if manifest.exists() else "")
        raise GraphsimInputError(
            f"{out_dir}: already holds a dataset ({held}); choose another --out or pass --overwrite"
        )
    for path in existing:
        path.unlink()
    manifest.unlink(missing_ok=True)


def write_manifest(out_dir: Path, manifest: dict[str, Any]) -> Path:
    """Write ``manifest.json`` (sorted keys, trailing newline)."""
    path = out_dir / MANIFEST_NAME
    path.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return path
