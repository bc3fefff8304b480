"""``DIR/manifest.json`` of a conversion, shaped like ``graphsim sim``'s: files, splits, counts, provenance.

Written to ``manifest.json.partial`` and renamed, after every log is in place, so a manifest
only ever describes a complete output folder. ``splits`` assigns whole logs (scenes) to
train / val / test with the simulator's rule, so windows of one scene never straddle splits;
``graphsim train --ignore-manifest`` splits 70/30 by pedestrian instead (the paper's protocol).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from graphsim.runtime import __version__
from graphsim.runtime.errors import GraphsimInputError
from graphsim.runtime.logio import partial_path

CONVERTER_VERSION = 1
COUNT_KEYS = (
    "frames",
    "objects",
    "pedestrians",
    "labelled_pedestrians",
    "crossing_pedestrians",
    "positive_windows",
    "negative_windows",
)


def check_split_fractions(fractions: tuple[float, float, float]) -> None:
    """Raise :class:`GraphsimInputError` unless (train, val, test) are >= 0 and sum to 1."""
    if min(fractions) < 0 or abs(sum(fractions) - 1.0) > 1e-6:
        raise GraphsimInputError(f"split fractions {fractions} must be >= 0 and sum to 1")


def split_logs(files: list[str], fractions: tuple[float, float, float]) -> dict[str, list[str]]:
    """Whole logs to train / val / test in file-name order (the simulator's rule).

    The first logs train, then val, then test; with three or more logs val and test get at
    least one each when their fraction is non-zero.

    Args:
        files: Log file names.
        fractions: (train, val, test) shares, summing to 1.

    Raises:
        GraphsimInputError: Negative fractions or a sum other than 1.
    """
    check_split_fractions(fractions)
    n = len(files)
    n_val, n_test = round(fractions[1] * n), round(fractions[2] * n)
    if n >= 3:
        n_val = max(n_val, 1) if fractions[1] > 0 else 0
        n_test = max(n_test, 1) if fractions[2] > 0 else 0
    n_train = max(n - n_val - n_test, 0)
    ordered = sorted(files)
    return {
        "train": ordered[:n_train],
        "val": ordered[n_train : n_train + n_val],
        "test": ordered[n_train + n_val :],
    }


def build_manifest(
    dataset: str,
    source: str,
    options: dict[str, Any],
    logs: list[dict[str, Any]],
    split_fractions: tuple[float, float, float],
) -> dict[str, Any]:
    """The manifest document.

    Args:
        dataset: ``"nuscenes"`` or ``"av2"``.
        source: The source path given on the command line.
        options: The conversion, label and protocol configuration (plain JSON values).
        logs: Per-log entries from :func:`graphsim.tools.convert.output.convert_all`.
        split_fractions: (train, val, test) shares of the logs.
    """
    totals = {key: sum(int(log[key]) for log in logs) for key in COUNT_KEYS}
    totals["logs"] = len(logs)
    return {
        "generator": f"graphsim convert {dataset}",
        "graphsim_version": __version__,
        "converter_version": CONVERTER_VERSION,
        "source": {"dataset": dataset, "path": source},
        "options": options,
        "files": [log["file"] for log in logs],
        "splits": split_logs([log["file"] for log in logs], split_fractions),
        "logs": logs,
        "totals": totals,
    }


def write_manifest(out_dir: Path, manifest: dict[str, Any]) -> Path:
    """Write ``out_dir/manifest.json`` atomically (temporary name, then rename)."""
    path = out_dir / "manifest.json"
    tmp = partial_path(path)
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path
