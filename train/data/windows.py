"""Training windows from labelled mcap logs, prepared by the runtime's own preprocessing.

Pipeline (:func:`prepare_dataset`):

1. Every ``*.mcap`` under the data folder is read (tracks frames through ``frame_from_proto``,
   the lane map, the labels); each labelled
   pedestrian's windows come from :func:`graphsim.runtime.preprocessing.protocol.sample_windows`.
2. Pedestrians are split: the manifest's per-log split when ``manifest.json`` lies next to the
   logs, else 70 / 30 by pedestrian, stratified by the pedestrian's label (a pedestrian never
   spans two splits; see :func:`split_pedestrians`).
3. Feature scales (Section III-D: max speed, length, width) are fitted on the training
   windows with a two-pass scheme: pass 1 prepares the training windows with unit scales, so
   the speed / length / width columns are the raw values of exactly the objects that become
   nodes, and takes their maxima; pass 2 prepares every window with the fitted scales. Both
   passes are :class:`graphsim.runtime.preprocessing.preprocessor.Preprocessor` — no second implementation.
4. The prepared tensors are cached as ``.npz`` keyed by a hash of the preprocessing, protocol
   and split settings and the content hashes of the data files.

Reading the logs and both preparation passes run one job per log through a :data:`LogMap`
(here by default; one Ray task per log with :func:`graphsim.runtime.apps.fleet.map_on_ray`), with the
same arrays either way: each window is prepared on its own and the scale fit is a maximum.

Windows are stored ragged (each its own node count) and padded per batch by :func:`collate`.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import hashlib
import json
import math
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from graphsim.runtime import PREPROCESS_VERSION
from graphsim.runtime.common.configio import from_dict, to_dict, to_json
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.mcap_log import iter_tracks, read_labels, read_map
from graphsim.runtime.preprocessing.config import FeatureScales, NodeFeatures, PreprocessConfig
from graphsim.runtime.preprocessing.inputs import DYNAMICS_DIM, GraphInputs
from graphsim.runtime.preprocessing.preprocessor import FEATURES_PER_SECTION, Preprocessor
from graphsim.runtime.preprocessing.protocol import ProtocolConfig, WindowSpec, sample_windows
from graphsim.runtime.preprocessing.rigid import RigidMotion, move_frame, move_lane_map
from graphsim.runtime.preprocessing.tracks import Frame, Window, frame_from_proto, window_from_frames
from graphsim.runtime.proto import pb

# (function, one item per log, description) -> the results in order.
LogMap = Callable[[Callable[[object], object], Sequence[object], str], list]

# Bumped whenever the cached arrays change meaning for the same inputs.
CACHE_FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
# Offsets of speed, length and width inside each 7-value feature section (Section III-D).
_SPEED, _LENGTH, _WIDTH = 4, 5, 6


class Split(enum.Enum):
    """Which part of the data a pedestrian belongs to."""

    TRAIN = "train"
    VAL = "val"
    TEST = "test"


class ScaleStatistic(enum.Enum):
    """Which statistic of the training windows' raw speed / length / width sets the feature scales."""

    MAX = "max"  # the maximum (Section III-D, literal): one track jump (a tracker glitch) sets the speed scale
    P99 = "p99"  # the 99th percentile of the non-zero values: robust to a few glitches


@dataclass(frozen=True)
class DataConfig:
    """How windows are sampled and split.

    Attributes:
        protocol: The window protocol (T, time to event, overlap).
        train_fraction: Share of pedestrians in the training split when there is no manifest.
        split_seed: Seed of the stratified pedestrian split.
        use_manifest: Use ``manifest.json``'s per-log split when present.
        test_family: Leave-one-family-out: re-split a generated benchmark's manifest so this
            layout family is the whole test split (``""``: the manifest's own split).
        fit_scales: Fit :class:`FeatureScales` on the training windows (else keep the config's).
        scale_statistic: The statistic fitted (:class:`ScaleStatistic`).
        world_rotation_deg: Rotate every log's world (tracks, ego, lane map) about the map origin
            by this angle before sampling (evaluation of orientation dependence; 0 = as recorded).
        max_frame_gap: A window whose consecutive frames are more than this many nominal frame
            periods apart is skipped (and counted): speeds assume the nominal grid.
    """

    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    train_fraction: float = 0.7
    split_seed: int = 0
    use_manifest: bool = True
    test_family: str = ""
    fit_scales: bool = True
    scale_statistic: ScaleStatistic = ScaleStatistic.MAX
    max_frame_gap: float = 1.5
    world_rotation_deg: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 < self.train_fraction < 1.0:
            raise GraphsimInputError(f"train_fraction must lie in (0, 1), got {self.train_fraction}")
        if self.max_frame_gap < 1.0:
            raise GraphsimInputError(f"max_frame_gap must be >= 1, got {self.max_frame_gap}")


@dataclass(frozen=True)
class WindowSet:
    """Prepared windows of one split, stored ragged (window i has its own node count N_i).

    Attributes:
        nodes: (sum N_i, T, Q) float32 node features, window after window.
        node_mask: (sum N_i,) float32 mask as the preprocessor gave it.
        adjacency: (sum T · N_i²,) float32 flattened (T, N_i, N_i) adjacency per window.
        node_offsets: (W + 1,) int64 start of window i in ``nodes``.
        adjacency_offsets: (W + 1,) int64 start of window i in ``adjacency``.
        ped_dynamics: (W, T, 4) float32.
        ego_dynamics: (W, T, 4) float32.
        labels: (W,) float32, 1 for crossing.
        tte_frames: (W,) int64 frames from the window's end to the event.
        end_timestamp_ns: (W,) int64 time of each window's last frame.
        pedestrian: (W,) int64 index into ``pedestrian_keys``.
        pedestrian_keys: ``"<log path relative to the data folder>::<track id>"``.
    """

    nodes: np.ndarray
    node_mask: np.ndarray
    adjacency: np.ndarray
    node_offsets: np.ndarray
    adjacency_offsets: np.ndarray
    ped_dynamics: np.ndarray
    ego_dynamics: np.ndarray
    labels: np.ndarray
    tte_frames: np.ndarray
    end_timestamp_ns: np.ndarray
    pedestrian: np.ndarray
    pedestrian_keys: tuple[str, ...]

    def __post_init__(self) -> None:
        w = self.labels.shape[0]
        if self.node_offsets.shape != (w + 1,) or self.adjacency_offsets.shape != (w + 1,):
            raise GraphsimInputError(f"window set offsets disagree with {w} windows")
        if self.nodes.shape[0] != self.node_offsets[-1] or self.adjacency.shape[0] != self.adjacency_offsets[-1]:
            raise GraphsimInputError("window set arrays disagree with their offsets")

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    @property
    def node_counts(self) -> np.ndarray:
        """(W,) int64 node count N_i of each window."""
        return np.diff(self.node_offsets)

    @property
    def num_positive(self) -> int:
        """Number of crossing windows."""
        return int(self.labels.sum())

    def window(self, i: int) -> GraphInputs:
        """Window ``i`` as unpadded single-target inputs."""
        a, b = int(self.node_offsets[i]), int(self.node_offsets[i + 1])
        n = b - a
        t = self.nodes.shape[1]
        adj = self.adjacency[self.adjacency_offsets[i] : self.adjacency_offsets[i + 1]].reshape(1, t, n, n)
        return GraphInputs(
            target_track_ids=(self.pedestrian_keys[self.pedestrian[i]],),
            nodes=np.ascontiguousarray(self.nodes[a:b].transpose(1, 0, 2)[None]),
            adjacency=adj,
            node_mask=self.node_mask[a:b][None],
            ped_dynamics=self.ped_dynamics[i : i + 1],
            ego_dynamics=self.ego_dynamics[i : i + 1],
        )

    def batch(self, indices: Sequence[int] | np.ndarray) -> GraphInputs:
        """Windows ``indices`` padded to their largest node count (see :func:`collate`)."""
        return collate([self.window(int(i)) for i in indices])

    def iter_batches(self, batch_size: int, by_node_count: bool = False) -> Iterator[tuple[np.ndarray, GraphInputs]]:
        """Consecutive batches (indices, inputs) in storage order, or in order of node count (stable)
        so that a batch's windows need little padding."""
        order = np.argsort(self.node_counts, kind="stable") if by_node_count else np.arange(len(self))
        for start in range(0, len(self), batch_size):
            idx = order[start : start + batch_size]
            yield idx, self.batch(idx)

    def to_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        """Arrays for ``np.savez`` (the keys carry ``prefix``)."""
        arrays = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "pedestrian_keys"}
        arrays["pedestrian_keys"] = np.asarray(self.pedestrian_keys, dtype=np.str_)
        return {f"{prefix}{k}": v for k, v in arrays.items()}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], prefix: str) -> WindowSet:
        """Inverse of :meth:`to_arrays`."""
        kwargs = {f.name: arrays[prefix + f.name] for f in dataclasses.fields(cls)}
        kwargs["pedestrian_keys"] = tuple(str(k) for k in kwargs["pedestrian_keys"])
        return cls(**kwargs)


def collate(items: Sequence[GraphInputs]) -> GraphInputs:
    """Stack inputs (each with any number of targets) padded to a common node count.

    Padded nodes get zero features, zero adjacency rows and columns with 1 on the diagonal,
    and mask 0 — the same padding the preprocessor applies within one frame.
    """
    if not items:
        raise GraphsimInputError("cannot collate zero windows")
    n = max(g.nodes.shape[2] for g in items)
    t, q = items[0].nodes.shape[1], items[0].nodes.shape[3]
    p = sum(g.num_targets for g in items)
    nodes = np.zeros((p, t, n, q), dtype=np.float32)
    adjacency = np.zeros((p, t, n, n), dtype=np.float32)
    mask = np.zeros((p, n), dtype=np.float32)
    row = 0
    for g in items:
        k, ni = g.num_targets, g.nodes.shape[2]
        nodes[row : row + k, :, :ni] = g.nodes
        adjacency[row : row + k, :, :ni, :ni] = g.adjacency
        pad = np.arange(ni, n)
        adjacency[row : row + k, :, pad, pad] = 1.0
        mask[row : row + k, :ni] = g.node_mask
        row += k
    return GraphInputs(
        target_track_ids=tuple(tid for g in items for tid in g.target_track_ids),
        nodes=nodes,
        adjacency=adjacency,
        node_mask=mask,
        ped_dynamics=np.concatenate([g.ped_dynamics for g in items]),
        ego_dynamics=np.concatenate([g.ego_dynamics for g in items]),
    )


@dataclass(frozen=True)
class PreparedData:
    """Every split's windows and the preprocessing they were made with.

    Attributes:
        splits: Windows per split (a split without pedestrians is absent).
        preprocess: The config used, with the fitted feature scales.
        data_hash: Hash of the data files, the manifest and the sampling settings.
        cache_key: Key of the cache entry (``data_hash`` plus the preprocessing config).
        stats: Counts of logs, pedestrians, windows and skipped windows.
    """

    splits: dict[Split, WindowSet]
    preprocess: PreprocessConfig
    data_hash: str
    cache_key: str
    stats: dict[str, int]

    def get(self, split: Split) -> WindowSet:
        """The windows of ``split``.

        Raises:
            GraphsimInputError: The data has no window in that split.
        """
        if split not in self.splits:
            have = ", ".join(s.value for s in self.splits) or "none"
            raise GraphsimInputError(f"the data has no '{split.value}' windows (splits present: {have})")
        return self.splits[split]

    def training_hash(self) -> str:
        """SHA-256 of the training windows' arrays (ModelMetadata.training_data_hash)."""
        h = hashlib.sha256()
        for name, arr in sorted(self.get(Split.TRAIN).to_arrays("").items()):
            h.update(name.encode())
            h.update(np.ascontiguousarray(arr).tobytes())
        return h.hexdigest()


@dataclass(frozen=True)
class LogData:
    """One labelled log in memory.

    Attributes:
        path: The file.
        name: Its path relative to the data folder (pedestrian keys and the manifest use it).
        lane_map: Its lane map.
        labels: Pedestrian labels by track id.
        frames: Its tracks frames in time order.
    """

    path: Path
    name: str
    lane_map: pb.LaneMap
    labels: dict[str, pb.PedestrianLabel]
    frames: tuple[Frame, ...]

    @property
    def timestamps_ns(self) -> np.ndarray:
        """(F,) int64 frame times."""
        return np.fromiter((f.timestamp_ns for f in self.frames), dtype=np.int64, count=len(self.frames))

    def presence(self, track_id: str) -> np.ndarray:
        """(F,) bool, whether ``track_id`` is observed in each frame."""
        return np.fromiter((track_id in f.track_ids for f in self.frames), dtype=bool, count=len(self.frames))


def _moved_log(log: LogData, motion: RigidMotion) -> LogData:
    """``log`` with its tracks and lane map moved together (labels are times: unchanged)."""
    return dataclasses.replace(
        log, lane_map=move_lane_map(log.lane_map, motion), frames=tuple(move_frame(f, motion) for f in log.frames)
    )


def discover_logs(data_dir: Path) -> list[Path]:
    """Every ``*.mcap`` under ``data_dir``, sorted by relative path.

    Raises:
        GraphsimInputError: The folder does not exist or holds no log.
    """
    if not data_dir.is_dir():
        raise GraphsimInputError(f"{data_dir}: data folder does not exist")
    logs = sorted(p for p in data_dir.rglob("*.mcap") if p.is_file())
    if not logs:
        raise GraphsimInputError(f"{data_dir}: no .mcap logs found")
    return logs


def load_log(path: Path, data_dir: Path) -> LogData:
    """Read one log's frames, lane map and labels.

    Raises:
        GraphsimInputError: The log has no lane map, no labels, or frames out of time order.
    """
    lane_map = read_map(path)
    if lane_map is None:
        raise GraphsimInputError(f"{path}: no LaneMap on the map topic; training needs labelled logs with a map")
    labels = read_labels(path)
    if labels is None:
        raise GraphsimInputError(f"{path}: no CrossingLabels on the labels topic; training needs labelled logs")
    frames = []
    for msg in iter_tracks(path):
        try:
            frames.append(frame_from_proto(msg))
        except GraphsimInputError as exc:
            raise GraphsimInputError(f"{path}: {exc}") from exc
    stamps = np.fromiter((f.timestamp_ns for f in frames), dtype=np.int64, count=len(frames))
    if len(stamps) > 1 and not (np.diff(stamps) > 0).all():
        bad = int(np.flatnonzero(np.diff(stamps) <= 0)[0]) + 1
        raise GraphsimInputError(f"{path}: tracks frame {bad} field 'timestamp_ns' is not after the previous frame")
    by_track: dict[str, pb.PedestrianLabel] = {}
    for label in labels.pedestrians:
        if label.track_id in by_track:
            raise GraphsimInputError(f"{path}: labels field 'track_id' '{label.track_id}' appears twice")
        by_track[label.track_id] = label
    return LogData(
        path=path,
        name=path.relative_to(data_dir).as_posix(),
        lane_map=lane_map,
        labels=by_track,
        frames=tuple(frames),
    )


def read_manifest_splits(data_dir: Path, test_family: str = "") -> dict[str, Split] | None:
    """Per-log splits from ``data_dir/manifest.json``, or ``None`` without a manifest.

    The manifest (written by ``graphsim sim``, ``tools/sim/sim_manifest.py``) has a field
    ``"splits"`` mapping ``train`` / ``val`` / ``test`` to lists of log paths relative to the
    data folder. With ``test_family``, the splits are derived from its scenes' layout families
    instead (:func:`graphsim.tools.dataset.manifest.manifest_family_splits`).

    Raises:
        GraphsimInputError: The manifest is malformed, names an unknown split or lists a log twice,
            or (``test_family``) has no scene of that family.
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
        from graphsim.tools.dataset.manifest import manifest_family_splits

        splits = manifest_family_splits(data, test_family, str(path))
    if not isinstance(splits, dict):
        raise GraphsimInputError(f"{path}: field 'splits' must map train/val/test to lists of log files")
    out: dict[str, Split] = {}
    for name, files in splits.items():
        try:
            split = Split(name)
        except ValueError:
            raise GraphsimInputError(f"{path}: field 'splits' has unknown split '{name}' (train/val/test)") from None
        if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
            raise GraphsimInputError(f"{path}: field 'splits.{name}' must be a list of file names")
        for f in files:
            if f in out:
                raise GraphsimInputError(f"{path}: log '{f}' is listed in two splits")
            out[f] = split
    return out


def split_pedestrians(pedestrians: Sequence[tuple[str, bool]], train_fraction: float, seed: int) -> dict[str, Split]:
    """Stratified split by pedestrian: each label class is shuffled and cut at ``train_fraction``.

    Args:
        pedestrians: (key, crossing) per pedestrian; keys must be unique.
        train_fraction: Share of each class that goes to training (rounded to the nearest count).
        seed: Shuffle seed.

    Returns:
        TRAIN or TEST per key; the crossing ratio of both parts matches the whole up to rounding.
    """
    rng = np.random.default_rng(seed)
    out: dict[str, Split] = {}
    for cls in (False, True):
        keys = sorted(k for k, c in pedestrians if c is cls)
        order = rng.permutation(len(keys))
        n_train = round(train_fraction * len(keys))
        for rank, i in enumerate(order):
            out[keys[i]] = Split.TRAIN if rank < n_train else Split.TEST
    if len(out) != len(pedestrians):
        raise GraphsimInputError("pedestrian keys must be unique")
    return out


def file_sha256(path: Path) -> str:
    """SHA-256 of a file's content."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _data_config_json(data_config: DataConfig) -> str:
    """Canonical JSON of the config; fields added later are left out at their defaults, so the
    hashes (and caches) of configs that predate them do not change."""
    d = to_dict(data_config)
    defaults = to_dict(DataConfig())
    for name in _LATER_FIELDS:
        if d[name] == defaults[name]:
            del d[name]
    return json.dumps(d, sort_keys=True, separators=(",", ":"))


_LATER_FIELDS = ("test_family", "scale_statistic", "world_rotation_deg")


def data_hash(data_dir: Path, logs: Sequence[Path], data_config: DataConfig) -> str:
    """Hash of the logs' content, the manifest and the sampling / split settings."""
    h = hashlib.sha256()
    h.update(f"cache-format-{CACHE_FORMAT_VERSION}".encode())
    h.update(_data_config_json(data_config).encode())
    for p in logs:
        h.update(p.relative_to(data_dir).as_posix().encode())
        h.update(file_sha256(p).encode())
    manifest = data_dir / MANIFEST_NAME
    if data_config.use_manifest and manifest.is_file():
        h.update(file_sha256(manifest).encode())
    return h.hexdigest()


def cache_key(data_hash_: str, preprocess: PreprocessConfig) -> str:
    """Cache entry key: the data hash, the preprocessing config and its code version."""
    h = hashlib.sha256()
    h.update(data_hash_.encode())
    h.update(f"preprocess-{PREPROCESS_VERSION}".encode())
    h.update(to_json(preprocess).encode())
    return h.hexdigest()[:32]


def default_cache_dir() -> Path:
    """``$GRAPHSIM_CACHE_DIR``, else ``$XDG_CACHE_HOME/graphsim/windows`` (``~/.cache``)."""
    if os.environ.get("GRAPHSIM_CACHE_DIR"):
        return Path(os.environ["GRAPHSIM_CACHE_DIR"])
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "graphsim" / "windows"


@dataclass
class _Pending:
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
    q = inputs.nodes.shape[-1]
    sections = inputs.nodes.reshape(*inputs.nodes.shape[:-1], q // FEATURES_PER_SECTION, FEATURES_PER_SECTION)
    return sections[..., [_SPEED, _LENGTH, _WIDTH]].reshape(-1, 3)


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


def _sample(
    logs: Sequence[LogData],
    manifest: dict[str, Split] | None,
    data_config: DataConfig,
    preprocess: PreprocessConfig,
) -> tuple[_Pending, dict[str, int]]:
    if data_config.protocol.window_frames != preprocess.window_frames:
        raise GraphsimInputError(
            f"protocol window_frames {data_config.protocol.window_frames} differs from the "
            f"preprocessing's {preprocess.window_frames}"
        )
    t = preprocess.window_frames
    pending = _Pending()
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
class _LogWindows:
    """Windows of one log to prepare with one config (a per-log job)."""

    lane_map: pb.LaneMap
    config: PreprocessConfig
    windows: tuple[Window, ...]
    track_ids: tuple[str, ...]


def _prepare_log(job: _LogWindows) -> list[GraphInputs]:
    pre = Preprocessor(job.lane_map, job.config)
    return [pre.prepare(w, targets=[tid]) for w, tid in zip(job.windows, job.track_ids, strict=True)]


def _log_maxima(job: _LogWindows) -> np.ndarray:
    """[speed, length, width] maxima over one log's windows prepared with unit scales."""
    return functools.reduce(np.maximum, map(_feature_maxima, _prepare_log(job)), np.zeros(3))


def _log_values(job: _LogWindows) -> list[np.ndarray]:
    """The non-zero [speed, length, width] values of one log's windows prepared with unit scales."""
    values = [_feature_values(g) for g in _prepare_log(job)]
    return [np.concatenate([np.zeros(0), *(v[k] for v in values)]) for k in range(3)]


def _jobs(
    logs: Sequence[LogData], pending: _Pending, indices: Sequence[int], config: PreprocessConfig
) -> tuple[list[list[int]], list[_LogWindows]]:
    """Windows ``indices`` grouped per log (in first-seen order), and one job per group."""
    by_log: dict[int, list[int]] = {}
    for i in indices:
        by_log.setdefault(pending.log_index[i], []).append(i)
    jobs = [
        _LogWindows(
            logs[li].lane_map,
            config,
            tuple(pending.windows[i] for i in idx),
            tuple(pending.specs[i].track_id for i in idx),
        )
        for li, idx in by_log.items()
    ]
    return list(by_log.values()), jobs


def _map_here(progress: bool) -> LogMap:
    def run(fn: Callable[[object], object], items: Sequence[object], desc: str) -> list:
        return [fn(x) for x in tqdm(items, desc=desc, unit="log", disable=not progress, leave=False)]

    return run


def _build_set(
    logs: Sequence[LogData],
    pending: _Pending,
    indices: Sequence[int],
    config: PreprocessConfig,
    map_logs: LogMap,
    desc: str,
) -> WindowSet:
    groups, jobs = _jobs(logs, pending, indices, config)
    prepared = {
        i: g
        for idx, gs in zip(groups, map_logs(_prepare_log, jobs, desc), strict=True)
        for i, g in zip(idx, gs, strict=True)
    }
    nodes, masks, adjs, ped, ego = [], [], [], [], []
    for i in indices:
        g = prepared[i]
        nodes.append(g.nodes[0].transpose(1, 0, 2))
        masks.append(g.node_mask[0])
        adjs.append(g.adjacency[0].ravel())
        ped.append(g.ped_dynamics[0])
        ego.append(g.ego_dynamics[0])
    keys = sorted({pending.keys[i] for i in indices})
    key_index = {k: j for j, k in enumerate(keys)}
    counts = np.array([len(m) for m in masks], dtype=np.int64)
    adj_sizes = np.array([len(a) for a in adjs], dtype=np.int64)
    t = pending.windows[indices[0]].num_frames if len(indices) else 0
    q = nodes[0].shape[-1] if nodes else 0
    return WindowSet(
        nodes=np.concatenate(nodes) if nodes else np.zeros((0, t, q), np.float32),
        node_mask=np.concatenate(masks) if masks else np.zeros(0, np.float32),
        adjacency=np.concatenate(adjs) if adjs else np.zeros(0, np.float32),
        node_offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        adjacency_offsets=np.concatenate([[0], np.cumsum(adj_sizes)]).astype(np.int64),
        ped_dynamics=np.stack(ped) if ped else np.zeros((0, t, DYNAMICS_DIM), np.float32),
        ego_dynamics=np.stack(ego) if ego else np.zeros((0, t, DYNAMICS_DIM), np.float32),
        labels=np.array([pending.specs[i].crossing for i in indices], dtype=np.float32),
        tte_frames=np.array([pending.specs[i].tte_frames for i in indices], dtype=np.int64),
        end_timestamp_ns=np.array([pending.windows[i].timestamps_ns[-1] for i in indices], dtype=np.int64),
        pedestrian=np.array([key_index[pending.keys[i]] for i in indices], dtype=np.int64),
        pedestrian_keys=tuple(keys),
    )


def _save_cache(path: Path, data: PreparedData) -> None:
    arrays: dict[str, np.ndarray] = {}
    for split, ws in data.splits.items():
        arrays.update(ws.to_arrays(f"{split.value}/"))
    meta = {
        "splits": [s.value for s in data.splits],
        "preprocess": to_dict(data.preprocess),
        "data_hash": data.data_hash,
        "cache_key": data.cache_key,
        "stats": data.stats,
    }
    arrays["meta"] = np.asarray(json.dumps(meta))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def _load_cache(path: Path) -> PreparedData:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    return PreparedData(
        splits={Split(s): WindowSet.from_arrays(arrays, f"{s}/") for s in meta["splits"]},
        preprocess=from_dict(PreprocessConfig, meta["preprocess"]),
        data_hash=meta["data_hash"],
        cache_key=meta["cache_key"],
        stats={k: int(v) for k, v in meta["stats"].items()},
    )


def cache_path(cache_dir: Path, key: str) -> Path:
    """Where the cache entry of ``key`` lives."""
    return cache_dir / f"windows-{key}.npz"


def prepare_dataset(
    data_dir: str | Path,
    preprocess: PreprocessConfig,
    data_config: DataConfig | None = None,
    cache_dir: str | Path | None = None,
    progress: bool = True,
    splits: Sequence[Split] | None = None,
    map_logs: LogMap | None = None,
) -> PreparedData:
    """Windows of every split of ``data_dir``, prepared with ``preprocess`` (cached).

    Args:
        data_dir: Folder of labelled ``.mcap`` logs (and optionally ``manifest.json``).
        preprocess: Preprocessing config; its ``scales`` are replaced by the fitted ones when
            ``data_config.fit_scales`` and the nodes carry GRAPHSIM features.
        data_config: Sampling and split settings.
        cache_dir: Cache folder; ``None`` disables the cache.
        progress: Show tqdm progress bars.
        splits: Prepare only these splits (evaluation); ``None`` prepares all. The split
            assignment itself always uses every pedestrian, so it never depends on this.
        map_logs: Runs the per-log jobs (reading, both passes); ``None``: here, in order.

    Returns:
        The prepared windows; ``PreparedData.preprocess`` is the config to train and deploy with.
    """
    data_dir = Path(data_dir)
    data_config = data_config or DataConfig()
    logs_paths = discover_logs(data_dir)
    dhash = data_hash(data_dir, logs_paths, data_config)
    wanted = tuple(Split) if splits is None else tuple(sorted(set(splits), key=lambda x: x.value))
    key = cache_key(dhash if splits is None else dhash + ",".join(w.value for w in wanted), preprocess)
    if cache_dir is not None:
        entry = cache_path(Path(cache_dir), key)
        if entry.is_file():
            return _load_cache(entry)

    manifest = read_manifest_splits(data_dir, data_config.test_family) if data_config.use_manifest else None
    map_logs = map_logs or _map_here(progress)
    logs = map_logs(functools.partial(load_log, data_dir=data_dir), logs_paths, "read logs")
    if data_config.world_rotation_deg != 0.0:
        motion = RigidMotion(angle_rad=math.radians(data_config.world_rotation_deg))
        logs = [_moved_log(log, motion) for log in logs]
    pending, stats = _sample(logs, manifest, data_config, preprocess)
    if not pending.windows:
        raise GraphsimInputError(f"{data_dir}: no labelled pedestrian has a window under the protocol")
    by_split = {s: [i for i, si in enumerate(pending.splits) if si is s] for s in Split}

    fitted = preprocess
    if data_config.fit_scales and preprocess.node_features is NodeFeatures.GRAPHSIM and by_split[Split.TRAIN]:
        unit = dataclasses.replace(preprocess, scales=FeatureScales(1.0, 1.0, 1.0))
        _, jobs = _jobs(logs, pending, by_split[Split.TRAIN], unit)
        if data_config.scale_statistic is ScaleStatistic.MAX:
            maxima = functools.reduce(np.maximum, map_logs(_log_maxima, jobs, "fit scales"), np.zeros(3))
        else:  # the 99th percentile of every non-zero value, robust to a few track jumps
            per_log = map_logs(_log_values, jobs, "fit scales")
            columns = [np.concatenate([np.zeros(0), *c]) for c in zip(*per_log, strict=True)] if per_log else []
            maxima = np.array([np.quantile(c, 0.99) if c.size else 0.0 for c in columns] or np.zeros(3))
        fitted = dataclasses.replace(preprocess, scales=fit_scales(maxima, preprocess.scales))

    prepared = {
        s: _build_set(logs, pending, idx, fitted, map_logs, f"prepare {s.value}")
        for s, idx in by_split.items()
        if idx and s in wanted
    }
    for s in Split:
        stats[f"{s.value}_windows"] = len(by_split[s])
        stats[f"{s.value}_positive"] = sum(pending.specs[i].crossing for i in by_split[s])
    data = PreparedData(splits=prepared, preprocess=fitted, data_hash=dhash, cache_key=key, stats=stats)
    if cache_dir is not None:
        _save_cache(cache_path(Path(cache_dir), key), data)
    return data
