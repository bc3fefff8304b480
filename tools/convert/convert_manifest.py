"""``DIR/manifest.json`` of a conversion, shaped like ``graphsim sim``'s: files, splits, counts, provenance.

Written last and atomically (:func:`graphsim.runtime.io.dataset_manifest.write_manifest`), after every log
is in place, so a manifest only ever describes a complete output folder. ``splits`` assigns
whole logs (scenes) to train / val / test with the simulator's rule
(:func:`graphsim.runtime.io.dataset_manifest.split_sizes`), so windows of one scene never straddle splits.
A single log cannot be split by log: it trains, and the manifest's ``notes`` say so;
``graphsim train --ignore-manifest`` splits 70/30 by pedestrian instead (the paper's protocol).
"""

from __future__ import annotations

from typing import Any

from graphsim.runtime import __version__
from graphsim.runtime.io.dataset_manifest import (
    COUNT_KEYS,
    positive_window_rate,
    split_files,
    split_of_file,
    summed_counts,
)

CONVERTER_VERSION = 1
# the shared per-log counts, with the converters' object count after the frames
CONVERT_COUNT_KEYS = (COUNT_KEYS[0], "objects", *COUNT_KEYS[1:])
SINGLE_LOG_NOTE = (
    "a single log cannot be split by log: it is all in 'train'; pass --ignore-manifest to graphsim train / eval "
    "to split its pedestrians 70/30 instead"
)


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
        split_fractions: (train, val, test) shares of the logs, assigned in file-name order.
    """
    totals: dict[str, Any] = summed_counts(logs, CONVERT_COUNT_KEYS)
    totals["logs"] = len(logs)
    totals["positive_window_rate"] = positive_window_rate(totals)
    files = [log["file"] for log in logs]
    splits = split_files(sorted(files), split_fractions)
    split_of = split_of_file(splits)
    return {
        "generator": f"graphsim convert {dataset}",
        "graphsim_version": __version__,
        "converter_version": CONVERTER_VERSION,
        "source": {"dataset": dataset, "path": source},
        "options": options,
        "files": files,
        "split_unit": "log",
        "splits": splits,
        "notes": [SINGLE_LOG_NOTE] if len(logs) == 1 else [],
        "logs": [{**log, "split": split_of[log["file"]]} for log in logs],
        "totals": totals,
    }
