"""Window sampling and the per-log preparation jobs of :func:`graphsim.train.data.windows.prepare_dataset`.

Owns pass 1 (:func:`sample_windows_of_logs`: every labelled pedestrian's windows under the
protocol, and each one's split), the per-log jobs both passes run through a :data:`LogMap`
(:class:`LogWindows`, :func:`log_jobs`, :func:`prepare_log`) and the scale fit's statistics
(:func:`log_maxima`, :func:`log_values`, :func:`fit_scales`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from graphsim.runtime.common.configio import to_dict
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.dataset_manifest import MANIFEST_NAME
from graphsim.runtime.preprocessing.config import FeatureScales, PreprocessConfig
from graphsim.runtime.preprocessing.inputs import GraphInputs
from graphsim.runtime.preprocessing.preprocessor import (
    COLUMN_LENGTH,
    COLUMN_SPEED,
    COLUMN_WIDTH,
    FEATURES_PER_SECTION,
    SECTION_COLUMNS,
    Preprocessor,
)
from graphsim.runtime.preprocessing.protocol import WindowSpec, sample_windows
from graphsim.runtime.preprocessing.tracks import Window, window_from_frames
from graphsim.runtime.proto import pb
from graphsim.train.data.config import DataConfig, Split
from graphsim.train.data.logs import (
    LogData,
    split_pedestrians,
)

# (function, one item per log, description) -> the results in order.
LogMap = Callable[[Callable[[object], object], Sequence[object], str], list]


@dataclass
class PendingWindows:
    """Windows sampled in pass 1, waiting for pass 2."""

    windows: list[Window] = field(default_factory=list)
    specs: list[WindowSpec] = field(default_factory=list)
    keys: list[str] = field(default_factory=list)
    splits: list[Split] = field(default_factory=list)
    log_index: list[int] = field(default_factory=list)


def _regular(window: Window, config: PreprocessConfig, max_gap: float) -> bool:
    gaps = np.diff(window.timestamps_ns) / config.frame_period_ns
    return bool((gaps <= max_gap).all())


def _feature_columns(inputs: GraphInputs) -> np.ndarray:
    """(K, 3) raw [speed, length, width] of every section of unit-scaled GRAPHSIM features."""
    layout = inputs.nodes[..., :SECTION_COLUMNS]  # map-context columns, if any, follow the sections
    sections = layout.reshape(*layout.shape[:-1], SECTION_COLUMNS // FEATURES_PER_SECTION, FEATURES_PER_SECTION)
    return sections[..., [COLUMN_SPEED, COLUMN_LENGTH, COLUMN_WIDTH]].reshape(-1, 3)


def _feature_maxima(inputs: GraphInputs) -> np.ndarray:
    """[speed, length, width] maxima (0 without nodes)."""
    columns = _feature_columns(inputs)
    return columns.max(axis=0) if columns.size else np.zeros(3)


def _feature_values(inputs: GraphInputs) -> list[np.ndarray]:
    """The non-zero speed, length and width values."""
    return [col[col > 0] for col in _feature_columns(inputs).T]


def fit_scales(maxima: np.ndarray, fallback: FeatureScales) -> FeatureScales:
    """Scales from raw [speed, length, width] maxima; a zero maximum keeps the fallback value."""
    values = [float(m) if m > 0 else d for m, d in zip(maxima, to_dict(fallback).values(), strict=True)]
    return FeatureScales(speed_mps=values[0], length_m=values[1], width_m=values[2])


def sample_windows_of_logs(
    logs: Sequence[LogData],
    manifest: dict[str, Split] | None,
    data_config: DataConfig,
    preprocess: PreprocessConfig,
) -> tuple[PendingWindows, dict[str, int]]:
    if data_config.protocol.window_frames != preprocess.window_frames:
        raise GraphsimInputError(
            f"protocol window_frames {data_config.protocol.window_frames} differs from the "
            f"preprocessing's {preprocess.window_frames}"
        )
    t = preprocess.window_frames
    pending = PendingWindows()
    stats = {"logs": len(logs), "pedestrians": 0, "windows": 0, "skipped_irregular": 0}
    peds: list[tuple[str, bool]] = []
    for li, log in enumerate(logs):
        stamps = log.timestamps_ns
        for tid, label in sorted(log.labels.items()):
            specs = sample_windows(stamps, log.presence(tid), label, data_config.protocol)
            if not specs:
                continue
            key = f"{log.name}::{tid}"
            peds.append((key, bool(label.crossing)))
            for spec in specs:
                window = window_from_frames(log.frames[spec.end_index - t + 1 : spec.end_index + 1], min_frames=t)
                if not _regular(window, preprocess, data_config.max_frame_gap):
                    stats["skipped_irregular"] += 1
                    continue
                pending.windows.append(window)
                pending.specs.append(spec)
                pending.keys.append(key)
                pending.log_index.append(li)
    stats["pedestrians"] = len(peds)
    stats["windows"] = len(pending.windows)
    if manifest is not None:
        by_log = {}
        for log in logs:
            if log.name not in manifest:
                raise GraphsimInputError(f"{log.path}: not listed in the manifest {MANIFEST_NAME}")
            by_log[log.name] = manifest[log.name]
        pending.splits = [by_log[logs[li].name] for li in pending.log_index]
    else:
        ped_split = split_pedestrians(peds, data_config.train_fraction, data_config.split_seed)
        pending.splits = [ped_split[k] for k in pending.keys]
    return pending, stats


@dataclass(frozen=True)
class LogWindows:
    """Windows of one log to prepare with one config (a per-log job).

    Attributes:
        lane_map: The log's map.
        config: The preprocessing.
        windows: Window k of target ``track_ids[k]``.
        track_ids: The target of each window.
        end_indices: Index of window k's last frame in the log: windows with equal indices hold
            the same frames.
    """

    lane_map: pb.LaneMap
    config: PreprocessConfig
    windows: tuple[Window, ...]
    track_ids: tuple[str, ...]
    end_indices: tuple[int, ...]

    def __post_init__(self) -> None:
        if not len(self.windows) == len(self.track_ids) == len(self.end_indices):
            counts = f"{len(self.windows)} windows, {len(self.track_ids)} targets, {len(self.end_indices)} end indices"
            raise GraphsimInputError(f"log job: {counts}")


def prepare_log(job: LogWindows) -> list[GraphInputs]:
    """Window k prepared for its target alone, unpadded: what ``Preprocessor.prepare(window,
    targets=[target])`` gives, array for array and bit for bit.

    The targets of one window (the same frames) are prepared in one call, as the runtime prepares a
    frame, so clustering, lane queries and the per-call overhead are shared; each target is then
    cut to its own node count (``GraphInputs.target``); ``own_widths`` keeps the batch's padded
    width out of every target's arrays.
    """
    pre = Preprocessor(job.lane_map, job.config)
    by_frames: dict[int, list[int]] = {}
    for k, end in enumerate(job.end_indices):
        by_frames.setdefault(end, []).append(k)
    out: dict[int, GraphInputs] = {}
    for members in by_frames.values():
        batch = pre.prepare(job.windows[members[0]], targets=[job.track_ids[k] for k in members], own_widths=True)
        out.update((k, batch.target(j)) for j, k in enumerate(members))
    return [out[k] for k in range(len(job.windows))]


def log_maxima(job: LogWindows) -> np.ndarray:
    """[speed, length, width] maxima over one log's windows prepared with unit scales."""
    return functools.reduce(np.maximum, map(_feature_maxima, prepare_log(job)), np.zeros(3))


def log_values(job: LogWindows) -> list[np.ndarray]:
    """The non-zero [speed, length, width] values of one log's windows prepared with unit scales."""
    values = [_feature_values(g) for g in prepare_log(job)]
    return [np.concatenate([np.zeros(0), *(v[k] for v in values)]) for k in range(3)]


def log_jobs(
    logs: Sequence[LogData], pending: PendingWindows, indices: Sequence[int], config: PreprocessConfig
) -> tuple[list[list[int]], list[LogWindows]]:
    """Windows ``indices`` grouped per log (in first-seen order), and one job per group."""
    by_log: dict[int, list[int]] = {}
    for i in indices:
        by_log.setdefault(pending.log_index[i], []).append(i)
    jobs = [
        LogWindows(
            logs[li].lane_map,
            config,
            tuple(pending.windows[i] for i in idx),
            tuple(pending.specs[i].track_id for i in idx),
            tuple(pending.specs[i].end_index for i in idx),
        )
        for li, idx in by_log.items()
    ]
    return list(by_log.values()), jobs


def map_here(progress: bool) -> LogMap:
    def run(fn: Callable[[object], object], items: Sequence[object], desc: str) -> list:
        return [fn(x) for x in tqdm(items, desc=desc, unit="log", disable=not progress, leave=False)]

    return run
