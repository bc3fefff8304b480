"""Argoverse 2 sensor log -> :class:`LogTracks` (10 Hz, the annotation sweeps).

Annotations are cuboids in the ego-vehicle frame at each lidar sweep; each is moved to the
city frame with the ``city_SE3_egovehicle`` pose of exactly the same timestamp:
``t_city = R_ego t + t_ego``, ``q_city = q_ego ⊗ q``. The frames are the annotation
timestamps (the pose file has many more). Feather files are read with pyarrow (the
``convert`` extra), imported only here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError, require_extra
from graphsim.tools.convert import quaternions
from graphsim.tools.convert.categories import AV2_CATEGORIES, ClutterPolicy, map_category
from graphsim.tools.convert.ego import AV2_EGO, EgoShape, ego_trajectory
from graphsim.tools.convert.logdata import LogTracks, TrackPart, stack_tracks

ANNOTATION_COLUMNS = (
    "timestamp_ns",
    "track_uuid",
    "category",
    "length_m",
    "width_m",
    "height_m",
    "qw",
    "qx",
    "qy",
    "qz",
    "tx_m",
    "ty_m",
    "tz_m",
)
POSE_COLUMNS = ("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
TEXT_COLUMNS = frozenset({"track_uuid", "category"})  # every other column is numeric


@dataclass(frozen=True)
class Av2Config:
    """Argoverse 2 conversion parameters.

    Attributes:
        clutter: What static clutter (bollards, cones, barrels, signs) becomes.
        ego: The ego vehicle's box.
        map_resolution_m: Largest centreline point spacing, m.
    """

    clutter: ClutterPolicy = ClutterPolicy.OTHER
    ego: EgoShape = AV2_EGO
    map_resolution_m: float = 0.5

    def __post_init__(self) -> None:
        if self.map_resolution_m <= 0:
            raise GraphsimInputError(f"invalid AV2 config {self}")


def is_log_dir(path: Path) -> bool:
    """Whether ``path`` looks like one AV2 log folder."""
    return (path / "annotations.feather").is_file()


def find_logs(src: Path) -> list[Path]:
    """``src`` itself when it is a log folder, else its log sub-folders (sorted)."""
    if is_log_dir(src):
        return [src]
    if not src.is_dir():
        raise GraphsimInputError(f"{src}: Argoverse 2 source folder not found")
    logs = sorted(p for p in src.iterdir() if p.is_dir() and is_log_dir(p))
    if not logs:
        raise GraphsimInputError(f"{src}: no Argoverse 2 log folder (with annotations.feather) found")
    return logs


def read_feather(path: Path, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The named columns of a feather file as numpy arrays.

    Raises:
        GraphsimInputError: Missing or unreadable file, a missing column, a null value, or a
            non-numeric column other than ``track_uuid`` / ``category``.
    """
    require_extra("pyarrow", "convert")
    import pyarrow as pa
    import pyarrow.feather as feather

    if not path.is_file():
        raise GraphsimInputError(f"{path}: file not found")
    try:
        table = feather.read_table(path)
    except (pa.ArrowException, OSError) as exc:
        raise GraphsimInputError(f"{path}: unreadable feather file: {exc}") from exc
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        raise GraphsimInputError(f"{path}: missing column(s) {', '.join(missing)}")
    out = {}
    for c in columns:
        col = table.column(c)
        numeric = pa.types.is_integer(col.type) or pa.types.is_floating(col.type)
        if c not in TEXT_COLUMNS and not numeric:
            raise GraphsimInputError(f"{path}: field '{c}' must be numeric, is {col.type}")
        if col.null_count:
            row = int(np.flatnonzero(col.is_null().to_numpy(zero_copy_only=False))[0])
            raise GraphsimInputError(f"{path}: record {row}: field '{c}' is null")
        out[c] = col.to_numpy(zero_copy_only=False)
    return out


def log_tracks(log_dir: Path, config: Av2Config) -> LogTracks:
    """Convert one log's annotations and ego poses.

    Raises:
        GraphsimInputError: Missing files or columns, timestamps out of order, an annotation
            without an ego pose at its timestamp, unknown categories, duplicate boxes.
    """
    ann_file = log_dir / "annotations.feather"
    pose_file = log_dir / "city_SE3_egovehicle.feather"
    ann = read_feather(ann_file, ANNOTATION_COLUMNS)
    pose = read_feather(pose_file, POSE_COLUMNS)
    pose_ns = pose["timestamp_ns"].astype(np.int64)
    bad = np.flatnonzero(np.diff(pose_ns) <= 0)
    if bad.size:
        raise GraphsimInputError(
            f"{pose_file}: record {bad[0] + 1}: field 'timestamp_ns' {pose_ns[bad[0] + 1]} is not after "
            f"{pose_ns[bad[0]]} (timestamps out of order)"
        )
    ann_ns = ann["timestamp_ns"].astype(np.int64)
    bad = np.flatnonzero(np.diff(ann_ns) < 0)
    if bad.size:
        raise GraphsimInputError(
            f"{ann_file}: record {bad[0] + 1}: field 'timestamp_ns' {ann_ns[bad[0] + 1]} is before "
            f"{ann_ns[bad[0]]} (timestamps out of order)"
        )
    frame_ns = np.unique(ann_ns)
    pose_row = np.searchsorted(pose_ns, frame_ns)
    pose_row_c = np.minimum(pose_row, pose_ns.size - 1)
    missing = np.flatnonzero(pose_ns[pose_row_c] != frame_ns)
    if missing.size:
        raise GraphsimInputError(
            f"{pose_file}: no ego pose at annotation timestamp {frame_ns[missing[0]]} ns ({ann_file})"
        )
    pose_q = quaternions.normalize(np.column_stack([pose[c] for c in ("qw", "qx", "qy", "qz")]))[pose_row_c]
    pose_t = np.column_stack([pose[c] for c in ("tx_m", "ty_m", "tz_m")]).astype(np.float64)[pose_row_c]
    ego = ego_trajectory(frame_ns, pose_t, pose_q, config.ego)

    frame = np.searchsorted(frame_ns, ann_ns)
    q_obj = quaternions.normalize(np.column_stack([ann[c] for c in ("qw", "qx", "qy", "qz")]))
    t_obj = np.column_stack([ann[c] for c in ("tx_m", "ty_m", "tz_m")]).astype(np.float64)
    xyz_city = quaternions.rotate(pose_q[frame], t_obj) + pose_t[frame]
    yaw_city = quaternions.yaw_rad(quaternions.multiply(pose_q[frame], q_obj))
    size = np.column_stack([ann[c] for c in ("length_m", "width_m", "height_m")]).astype(np.float64)

    uuids = ann["track_uuid"].astype(str)
    names = ann["category"].astype(str)
    track_ids: list[str] = []
    categories: list[int] = []
    parts: list[TrackPart] = []
    for uuid in np.unique(uuids):
        rows = np.flatnonzero(uuids == uuid)
        first = int(rows[0])
        cats = set(names[rows].tolist())
        if len(cats) != 1:
            raise GraphsimInputError(f"{ann_file}: record {first}: track '{uuid}' changes category {sorted(cats)}")
        category = map_category(AV2_CATEGORIES, names[first], config.clutter, f"{ann_file}: record {first}")
        if np.unique(frame[rows]).size != rows.size:
            raise GraphsimInputError(f"{ann_file}: track '{uuid}' has two boxes at one timestamp")
        if category is None:
            continue
        track_ids.append(str(uuid))
        categories.append(int(category))
        parts.append((frame[rows].astype(np.int64), xyz_city[rows], yaw_city[rows], size[rows]))
    return LogTracks(ego=ego, objects=stack_tracks(track_ids, categories, parts))
