"""PePScenes-style crossing label files (CSV or JSON), layout documented in ``docs/converters.md``.

One record per pedestrian: ``instance_token`` (or ``track_id``), ``crossing`` (true/false,
1/0), and the crossing start / end either as ``crossing_start_ns`` / ``crossing_end_ns``
(timestamps, ns) or as ``crossing_start_frame`` / ``crossing_end_frame`` (0-based indices into
the converted 10 Hz frames of the pedestrian's scene). Empty, null or -1 means not seen.
The front-view span is always computed from geometry (the file has none); labels from a file
have ``derived = False``.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.proto import pb

_TRUE = {"1", "true", "yes", "y", "t"}
_FALSE = {"0", "false", "no", "n", "f"}


@dataclass(frozen=True)
class FileLabel:
    """One record of a label file.

    Attributes:
        track_id: The pedestrian's instance token / track id.
        crossing: Annotated crossing flag.
        start: Crossing start (ns or frame index, per ``unit``), None if not seen.
        end: Crossing end, None if not seen.
        unit: ``"ns"`` or ``"frame"``.
        where: File and record, for errors.
    """

    track_id: str
    crossing: bool
    start: int | None
    end: int | None
    unit: str
    where: str


def _flag(value: Any, where: str) -> bool:
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    raise GraphsimInputError(f"{where}: field 'crossing' must be true/false or 1/0, got {value!r}")


def _time(value: Any, field: str, where: str) -> int | None:
    if value is None or (isinstance(value, str) and value.strip() == ""):
        return None
    try:
        number = int(str(value).strip()) if not isinstance(value, int | float) else int(value)
    except ValueError:
        raise GraphsimInputError(f"{where}: field '{field}' must be an integer, got {value!r}") from None
    if isinstance(value, float) and not value.is_integer():
        raise GraphsimInputError(f"{where}: field '{field}' must be an integer, got {value!r}")
    return None if number == -1 else number


def _record(row: dict[str, Any], where: str) -> FileLabel:
    track_id = row.get("instance_token", row.get("track_id"))
    if not track_id:
        raise GraphsimInputError(f"{where}: needs field 'instance_token' (or 'track_id')")
    if "crossing" not in row:
        raise GraphsimInputError(f"{where}: needs field 'crossing'")
    has_ns = "crossing_start_ns" in row or "crossing_end_ns" in row
    has_frame = "crossing_start_frame" in row or "crossing_end_frame" in row
    if has_ns == has_frame:
        raise GraphsimInputError(
            f"{where}: give crossing_start_ns/crossing_end_ns or crossing_start_frame/crossing_end_frame (one pair)"
        )
    unit = "ns" if has_ns else "frame"
    start = _time(row.get(f"crossing_start_{unit}"), f"crossing_start_{unit}", where)
    end = _time(row.get(f"crossing_end_{unit}"), f"crossing_end_{unit}", where)
    if start is not None and end is not None and end < start:
        raise GraphsimInputError(f"{where}: crossing end {end} is before its start {start}")
    return FileLabel(str(track_id), _flag(row["crossing"], where), start, end, unit, where)


def read_label_file(path: str | Path) -> dict[str, FileLabel]:
    """Read a CSV (header row) or JSON (a list of records, or an object keyed by instance token) label file.

    Raises:
        GraphsimInputError: Unreadable file, a malformed record, or a pedestrian listed twice.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise GraphsimInputError(f"{path}: label file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise GraphsimInputError(f"{path}: unreadable label file: {exc}") from exc
    rows: list[tuple[str, Any]]
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise GraphsimInputError(f"{path}: unreadable label file: {exc}") from exc
        if isinstance(data, dict):
            rows = [
                (f"{path}: record '{k}'", {"instance_token": k, **v} if isinstance(v, dict) else v)
                for k, v in data.items()
            ]
        elif isinstance(data, list):
            rows = [(f"{path}: record {i}", r) for i, r in enumerate(data)]
        else:
            raise GraphsimInputError(f"{path}: a JSON label file is a list of records or an object of records")
    elif path.suffix.lower() == ".csv":
        reader = csv.DictReader(text.splitlines())
        rows = [(f"{path}: line {i + 2}", dict(r)) for i, r in enumerate(reader)]
    else:
        raise GraphsimInputError(f"{path}: label files must end in .csv or .json")
    labels: dict[str, FileLabel] = {}
    for where, row in rows:
        if not isinstance(row, dict):
            raise GraphsimInputError(f"{where}: not a JSON object of label fields, got {row!r}")
        label = _record(row, where)
        if label.track_id in labels:
            raise GraphsimInputError(f"{where}: pedestrian '{label.track_id}' is listed twice")
        labels[label.track_id] = label
    return labels


def _to_ns(value: int | None, label: FileLabel, timestamps_ns: np.ndarray) -> int:
    if value is None:
        return 0
    if label.unit == "ns":
        return value
    if not 0 <= value < timestamps_ns.size:
        raise GraphsimInputError(f"{label.where}: frame index {value} outside the scene's {timestamps_ns.size} frames")
    return int(timestamps_ns[value])


def apply_file_labels(
    ped_ids: Sequence[str],
    geometric: Sequence[pb.PedestrianLabel],
    file_labels: dict[str, FileLabel],
    timestamps_ns: np.ndarray,
) -> list[pb.PedestrianLabel]:
    """Labels of the pedestrians that the file lists: crossing fields from the file, front view from geometry.

    Args:
        ped_ids: Every pedestrian track of the log.
        geometric: Derived labels (for the front-view span; pedestrians never in front view have none).
        file_labels: The label file's records.
        timestamps_ns: (F,) the log's frame times, for frame-index records.

    Returns:
        One ``derived = False`` label per pedestrian of the log that the file lists, in ``ped_ids`` order.
    """
    view = {label.track_id: label for label in geometric}
    out = []
    for track_id in ped_ids:
        record = file_labels.get(track_id)
        if record is None:
            continue
        label = view.get(track_id, pb.PedestrianLabel())
        out.append(
            pb.PedestrianLabel(
                track_id=track_id,
                crossing=record.crossing,
                crossing_start_ns=_to_ns(record.start, record, timestamps_ns),
                crossing_end_ns=_to_ns(record.end, record, timestamps_ns),
                front_view_start_ns=label.front_view_start_ns,
                front_view_end_ns=label.front_view_end_ns,
                derived=False,
            )
        )
    return out
