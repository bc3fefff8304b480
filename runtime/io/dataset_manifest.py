"""The dataset folder ``graphsim sim`` and ``graphsim convert`` write: labelled logs plus ``manifest.json``.

One implementation of what both tools share, so the trainer (``graphsim.train.data.windows``, which
reads the manifest's ``splits``: ``train`` / ``val`` / ``test`` -> log paths relative to the
folder) sees the same layout whichever tool made the data:

* the split rule (whole scenes or logs, in order, to train / val / test) and the split of each
  log file it implies,
* the per-log counts (frames, pedestrians, labels, windows under the paper's protocol) and
  their totals with the positive-window rate,
* folder hygiene: a folder that already holds a dataset is refused unless overwriting, a
  failed run removes the logs it wrote, and the manifest is written last and atomically, so
  a manifest only ever describes a complete folder,
* reading a manifest's splits back, checked (:func:`read_splits`, what the trainer uses).

It lives in the runtime tier, torch-free, because the tools that write such a folder and the
training that reads it both sit above the runtime.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.mcap_log import partial_path
from graphsim.runtime.preprocessing.protocol import ProtocolConfig, sample_windows
from graphsim.runtime.proto import pb

MANIFEST_NAME = "manifest.json"
SPLITS = ("train", "val", "test")
# the per-log counts every dataset manifest gives (a tool may add its own, e.g. the converters' objects)
COUNT_KEYS = (
    "frames",
    "pedestrians",
    "labelled_pedestrians",
    "crossing_pedestrians",
    "positive_windows",
    "negative_windows",
)


def check_split_fractions(fractions: Sequence[float], what: str = "split fractions") -> None:
    """Raise :class:`GraphsimInputError` naming ``what`` unless (train, val, test) are 3 shares >= 0 summing to 1."""
    if len(fractions) != 3 or min(fractions) < 0 or abs(sum(fractions) - 1.0) > 1e-6:
        raise GraphsimInputError(f"{what} {tuple(fractions)} must be three shares >= 0 that sum to 1")


def split_sizes(n: int, fractions: Sequence[float]) -> tuple[int, int, int]:
    """Numbers of items (scenes or logs) in train / val / test.

    Rounded shares, except that with two or more items the test split gets at least one
    when its share is non-zero, and with three or more the validation split too, so a small
    dataset can still be evaluated; at least one item trains unless the train share is 0. A
    single item therefore only trains: one log cannot be split by log (``graphsim train
    --ignore-manifest`` splits its pedestrians 70 / 30 instead).

    Args:
        n: Number of items.
        fractions: (train, val, test) shares summing to 1.
    """
    check_split_fractions(fractions)
    n_val, n_test = round(fractions[1] * n), round(fractions[2] * n)
    if fractions[0] == 0:  # nothing trains: test takes what validation does not
        n_val = min(n_val, n)
        return 0, n_val, n - n_val
    if n >= 2 and fractions[2] > 0:
        n_test = max(n_test, 1)
    if n >= 3 and fractions[1] > 0:
        n_val = max(n_val, 1)
    # at least one item trains
    n_test = min(n_test, max(n - 1, 0))
    n_val = min(n_val, max(n - 1 - n_test, 0))
    return n - n_val - n_test, n_val, n_test


def split_of_index(index: int, n: int, fractions: Sequence[float]) -> str:
    """Split of the ``index``-th of ``n`` ordered items: the first train, then val, then test."""
    n_train, n_val, _ = split_sizes(n, fractions)
    if index < n_train:
        return "train"
    return "val" if index < n_train + n_val else "test"


def split_files(files: Sequence[str], fractions: Sequence[float]) -> dict[str, list[str]]:
    """Log files, in the given order, to train / val / test (see :func:`split_sizes`)."""
    out: dict[str, list[str]] = {s: [] for s in SPLITS}
    for i, name in enumerate(files):
        out[split_of_index(i, len(files), fractions)].append(name)
    return out


def family_split(families: Sequence[str], test_family: str, fractions: Sequence[float]) -> list[str]:
    """Leave-one-family-out split of ordered items (scenes) with the given layout families.

    The items of ``test_family`` are the whole test split; the others, in order, split into
    train / val with the train and val shares of ``fractions`` (renormalised, no test share) by
    the rule of :func:`split_sizes`.

    Args:
        families: Per item, its family name.
        test_family: The family left out (held out for testing).
        fractions: (train, val, test) shares; the test share is ignored.

    Raises:
        GraphsimInputError: No item has ``test_family`` (the message lists the families present).
    """
    check_split_fractions(fractions)
    if test_family not in families:
        have = ", ".join(sorted(set(families))) or "none"
        raise GraphsimInputError(f"test family '{test_family}' has no scene (families present: {have})")
    train, val = float(fractions[0]), float(fractions[1])
    rest = (train / (train + val), val / (train + val), 0.0) if train + val > 0 else (1.0, 0.0, 0.0)
    others = [i for i, f in enumerate(families) if f != test_family]
    out = ["test"] * len(families)
    for k, i in enumerate(others):
        out[i] = split_of_index(k, len(others), rest)
    return out


def manifest_family_splits(manifest: Any, test_family: str, where: str) -> dict[str, list[str]]:
    """A ``graphsim sim`` manifest's logs re-split leaving ``test_family`` out (see :func:`family_split`).

    Uses each scene's ``layout.family``, its logs' ``file`` and the manifest's ``config.split``.

    Raises:
        GraphsimInputError: Naming ``where`` (the manifest's path) and the field, when the manifest
            has no per-scene layout family (not a generated benchmark) or lacks the family.
    """
    scenes = manifest.get("scenes") if isinstance(manifest, dict) else None
    if not isinstance(scenes, list):
        raise GraphsimInputError(f"{where}: field 'scenes' is missing; a family split needs a generated benchmark")
    families, files = [], []
    for i, scene in enumerate(scenes):
        layout = scene.get("layout") if isinstance(scene, dict) else None
        family = layout.get("family") if isinstance(layout, dict) else None
        if not isinstance(family, str):
            raise GraphsimInputError(
                f"{where}: field 'scenes[{i}].layout.family' is missing; a family split needs a generated benchmark"
            )
        families.append(family)
        files.append([log["file"] for log in scene.get("logs", [])])
    try:
        fractions = tuple(float(f) for f in manifest["config"]["split"])
    except (KeyError, TypeError, ValueError) as exc:
        raise GraphsimInputError(f"{where}: field 'config.split' must be three shares") from exc
    try:
        split = family_split(families, test_family, fractions)
    except GraphsimInputError as exc:
        raise GraphsimInputError(f"{where}: {exc}") from None
    return group_splits(files, split)


def group_splits(groups: Sequence[Sequence[str]], split_of_group: Sequence[str]) -> dict[str, list[str]]:
    """Log files of whole groups (scenes) to the split of their group, in group then file order.

    Args:
        groups: Per group, its log files.
        split_of_group: Per group, ``"train"``, ``"val"`` or ``"test"``.
    """
    out: dict[str, list[str]] = {s: [] for s in SPLITS}
    for s, names in zip(split_of_group, groups, strict=True):
        out[s].extend(names)
    return out


def split_of_file(splits: dict[str, list[str]]) -> dict[str, str]:
    """Log file -> its split, from a manifest's ``splits``."""
    return {f: s for s, names in splits.items() for f in names}


def label_counts(
    timestamps_ns: np.ndarray,
    labels: Sequence[pb.PedestrianLabel],
    presence: Callable[[str], np.ndarray],
    protocol: ProtocolConfig,
) -> dict[str, int]:
    """The label and window counts of one log under the protocol (the trainer samples the same windows).

    Args:
        timestamps_ns: (F,) int64 frame times of the log, ns.
        labels: The log's pedestrian labels.
        presence: track id -> (F,) bool, observed in each frame.
        protocol: Window protocol.

    Returns:
        ``labelled_pedestrians``, ``crossing_pedestrians``, ``positive_windows`` (windows of
        crossing pedestrians) and ``negative_windows`` (of the others).
    """
    positive = negative = 0
    for label in labels:
        windows = sample_windows(timestamps_ns, presence(label.track_id), label, protocol)
        if label.crossing:
            positive += len(windows)
        else:
            negative += len(windows)
    return {
        "labelled_pedestrians": len(labels),
        "crossing_pedestrians": sum(1 for label in labels if label.crossing),
        "positive_windows": positive,
        "negative_windows": negative,
    }


def summed_counts(entries: Iterable[dict[str, Any]], keys: Sequence[str] = COUNT_KEYS) -> dict[str, int]:
    """Per key of ``keys`` (in that order), its sum over the entries (per-log manifest items)."""
    totals = dict.fromkeys(keys, 0)
    for entry in entries:
        for key in keys:
            totals[key] += int(entry[key])
    return totals


def positive_window_rate(counts: dict[str, Any]) -> float:
    """Share of positive windows in counts with ``positive_windows`` / ``negative_windows``, to 4 places (0 if none)."""
    windows = counts["positive_windows"] + counts["negative_windows"]
    return round(counts["positive_windows"] / windows, 4) if windows else 0.0


def _existing_logs(log_dir: Path) -> list[Path]:
    return sorted(log_dir.glob("*.mcap")) if log_dir.is_dir() else []


def prepare_output_dir(out_dir: Path, log_dir: Path, overwrite: bool) -> None:
    """Make sure a dataset folder holds nothing a new run would leave stale, and create it.

    Args:
        out_dir: The folder that gets ``manifest.json``.
        log_dir: Where the logs go (``out_dir`` itself or a sub-folder).
        overwrite: Delete an existing manifest and logs instead of refusing.

    Raises:
        GraphsimInputError: It already holds a manifest or logs and ``overwrite`` is false.
    """
    existing = _existing_logs(log_dir)
    manifest = out_dir / MANIFEST_NAME
    if existing or manifest.exists():
        if not overwrite:
            held = f"{len(existing)} logs" + (f", {MANIFEST_NAME}" if manifest.exists() else "")
            raise GraphsimInputError(
                f"{out_dir}: already holds a dataset ({held}); choose another --out or pass --overwrite"
            )
        # the manifest goes first: an interrupted clean-up must not leave it describing missing logs
        manifest.unlink(missing_ok=True)
        for path in existing:
            path.unlink()
    log_dir.mkdir(parents=True, exist_ok=True)


@contextmanager
def removing_new_logs_on_failure(log_dir: Path) -> Iterator[None]:
    """On any exception inside the block, delete the logs (and ``.partial`` files) that appeared in ``log_dir``."""
    before = set(log_dir.glob("*.mcap*")) if log_dir.is_dir() else set()
    try:
        yield
    except BaseException:
        for path in sorted(set(log_dir.glob("*.mcap*")) - before):
            path.unlink(missing_ok=True)
        raise


def write_manifest(out_dir: Path, manifest: dict[str, Any]) -> Path:
    """Write ``out_dir/manifest.json`` (sorted keys, so the same run gives the same bytes) atomically."""
    path = out_dir / MANIFEST_NAME
    tmp = partial_path(path)
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def read_splits(data_dir: Path, test_family: str = "") -> dict[str, str] | None:
    """Log file (relative to ``data_dir``) -> ``"train"`` / ``"val"`` / ``"test"`` from its manifest.

    The manifest's ``splits``, or with ``test_family`` the leave-one-family-out split of its scenes
    (:func:`manifest_family_splits`).

    Returns:
        ``None`` when ``data_dir`` has no manifest.

    Raises:
        GraphsimInputError: Naming the manifest: unreadable JSON, ``splits`` missing or not lists
            of file names, an unknown split, a log listed twice, or (``test_family``) no scene of
            that family.
    """
    path = data_dir / MANIFEST_NAME
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise GraphsimInputError(f"{path}: not readable JSON: {exc}") from exc
    splits = data.get("splits") if isinstance(data, dict) else None
    if test_family:
        splits = manifest_family_splits(data, test_family, str(path))
    if not isinstance(splits, dict):
        raise GraphsimInputError(f"{path}: field 'splits' must map train/val/test to lists of log files")
    out: dict[str, str] = {}
    for name, files in splits.items():
        if name not in SPLITS:
            raise GraphsimInputError(f"{path}: field 'splits' has unknown split '{name}' (train/val/test)")
        if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
            raise GraphsimInputError(f"{path}: field 'splits.{name}' must be a list of file names")
        for f in files:
            if f in out:
                raise GraphsimInputError(f"{path}: log '{f}' is listed in two splits")
            out[f] = name
    return out
