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
same arrays either way: each window's arrays are those of its own one-target preparation (the
targets of one window are prepared together, :func:`graphsim.train.data.sampling.prepare_log`) and
the scale fit is a maximum.

Windows are stored ragged (each its own node count) and padded per batch by :func:`collate`.

This module owns the prepared sets (:class:`WindowSet`, :class:`PreparedData`, :func:`collate`),
the cache and :func:`prepare_dataset`; the settings are :mod:`graphsim.train.data.config`, reading
logs and splits :mod:`graphsim.train.data.logs`, sampling and the per-log jobs
:mod:`graphsim.train.data.sampling`.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphsim.runtime import PREPROCESS_VERSION
from graphsim.runtime.common.configio import from_dict, to_dict
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.inference.batching import concat_inputs
from graphsim.runtime.io.dataset_manifest import MANIFEST_NAME
from graphsim.runtime.preprocessing.config import FeatureScales, NodeFeatures, PreprocessConfig
from graphsim.runtime.preprocessing.inputs import DYNAMICS_DIM, GraphInputs
from graphsim.runtime.preprocessing.rigid import RigidMotion
from graphsim.train.data.config import DataConfig, ScaleStatistic, Split
from graphsim.train.data.logs import (
    LogData,
    discover_logs,
    load_log,
    moved_log,
    read_manifest_splits,
)
from graphsim.train.data.sampling import (
    LogMap,
    PendingWindows,
    fit_scales,
    log_jobs,
    log_maxima,
    log_values,
    map_here,
    prepare_log,
    sample_windows_of_logs,
)

# Bumped whenever the cached arrays change meaning for the same inputs.
CACHE_FORMAT_VERSION = 1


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
    """Stack inputs (each with any number of targets) padded to a common node count
    (:func:`~graphsim.runtime.inference.batching.concat_inputs`, the padding the preprocessor applies
    within one frame)."""
    if not items:
        raise GraphsimInputError("cannot collate zero windows")
    return concat_inputs(items)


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
    h.update(json.dumps(preprocess.to_stable_dict(), sort_keys=True, separators=(",", ":")).encode())
    return h.hexdigest()[:32]


def default_cache_dir() -> Path:
    """``$GRAPHSIM_CACHE_DIR``, else ``$XDG_CACHE_HOME/graphsim/windows`` (``~/.cache``)."""
    if os.environ.get("GRAPHSIM_CACHE_DIR"):
        return Path(os.environ["GRAPHSIM_CACHE_DIR"])
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "graphsim" / "windows"


def _build_set(
    logs: Sequence[LogData],
    pending: PendingWindows,
    indices: Sequence[int],
    config: PreprocessConfig,
    map_logs: LogMap,
    desc: str,
) -> WindowSet:
    groups, jobs = log_jobs(logs, pending, indices, config)
    prepared = {
        i: g
        for idx, gs in zip(groups, map_logs(prepare_log, jobs, desc), strict=True)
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
    # Fits started together prepare the same entry side by side: each writes its own temporary file
    # (a shared name would be moved away by the first writer, or written by two at once), and the
    # last complete one is renamed into place; the entries are equal, so which one wins does not matter.
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".partial.npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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
    map_logs = map_logs or map_here(progress)
    logs = map_logs(functools.partial(load_log, data_dir=data_dir), logs_paths, "read logs")
    if data_config.world_rotation_deg != 0.0:
        motion = RigidMotion(angle_rad=math.radians(data_config.world_rotation_deg))
        logs = [moved_log(log, motion) for log in logs]
    pending, stats = sample_windows_of_logs(logs, manifest, data_config, preprocess)
    if not pending.windows:
        raise GraphsimInputError(f"{data_dir}: no labelled pedestrian has a window under the protocol")
    by_split = {s: [i for i, si in enumerate(pending.splits) if si is s] for s in Split}

    fitted = preprocess
    if data_config.fit_scales and preprocess.node_features is NodeFeatures.GRAPHSIM and by_split[Split.TRAIN]:
        unit = dataclasses.replace(preprocess, scales=FeatureScales(1.0, 1.0, 1.0))
        _, jobs = log_jobs(logs, pending, by_split[Split.TRAIN], unit)
        if data_config.scale_statistic is ScaleStatistic.MAX:
            maxima = functools.reduce(np.maximum, map_logs(log_maxima, jobs, "fit scales"), np.zeros(3))
        else:  # the 99th percentile of every non-zero value, robust to a few track jumps
            per_log = map_logs(log_values, jobs, "fit scales")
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
