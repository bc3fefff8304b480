"""How often the ego's lane of the ego-path context (its nearest centreline, no heading check) points
away from the ego's heading: per layout family of a ``graphsim sim`` benchmark, the share of ego
frames whose nearest lane within ``lane_search_radius_m`` runs more than 45° and more than 90° off
the ego's yaw at the ego's projection, and the share with no lane in reach.

``python docs/results/ego_lane_heading.py JSON DATA_DIR [DATA_DIR ...]`` reads every log each
benchmark's manifest lists and writes one entry per benchmark, keyed by its folder's name.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from graphsim.runtime.io.dataset_manifest import MANIFEST_NAME
from graphsim.runtime.io.mcap_log import iter_tracks, load_map
from graphsim.runtime.lanes import LaneIndex
from graphsim.runtime.preprocessing.config import PreprocessConfig


def lane_heading_rad(centerline_m: np.ndarray, s_m: np.ndarray) -> np.ndarray:
    """Direction of a (N, 2) centreline at arc lengths (K,) m, rad."""
    seg = np.diff(centerline_m, axis=0)
    ends_m = np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))
    j = np.minimum(np.searchsorted(ends_m, s_m, side="left"), len(seg) - 1)
    return np.arctan2(seg[j, 1], seg[j, 0])


def log_counts(path: Path, radius_m: float) -> np.ndarray:
    """[frames, > 45°, > 90°, no lane] of one log's ego."""
    lanes = LaneIndex.from_proto(load_map(path))
    ego = np.array([(f.ego.x, f.ego.y, f.ego.yaw) for f in iter_tracks(path)], dtype=np.float64)
    lane, s_m = lanes.nearest_lane_and_arc_m(np.ascontiguousarray(ego[:, :2]), radius_m)
    off_rad = np.full(len(ego), np.nan)
    for k in np.unique(lane[lane >= 0]):
        at = lane == k
        d = lane_heading_rad(lanes.centerline(int(k)), s_m[at]) - ego[at, 2]
        off_rad[at] = np.abs((d + np.pi) % (2 * np.pi) - np.pi)
    found = lane >= 0
    return np.array([len(ego), np.sum(off_rad[found] > np.pi / 4), np.sum(off_rad[found] > np.pi / 2), np.sum(~found)])


def benchmark_counts(data_dir: Path, radius_m: float) -> dict[str, dict[str, float]]:
    """:func:`log_counts` over a benchmark's logs, as shares per layout family."""
    path = data_dir / MANIFEST_NAME
    if not path.is_file():
        raise SystemExit(f"{path}: no benchmark manifest (a `graphsim sim` output folder is needed)")
    manifest = json.loads(path.read_text())
    counts: dict[str, np.ndarray] = defaultdict(lambda: np.zeros(4, dtype=np.int64))
    for scene in manifest["scenes"]:
        # a benchmark from a network file (``sim --net``) has one layout and no family
        family = scene.get("layout", {}).get("family", "network file")
        for entry in scene["logs"]:
            counts[family] += log_counts(data_dir / entry["file"], radius_m)
    return {
        family: {
            "frames": int(c[0]),
            "off_45deg": round(float(c[1] / c[0]), 5),
            "off_90deg": round(float(c[2] / c[0]), 5),
            "no_lane": round(float(c[3] / c[0]), 5),
        }
        for family, c in sorted(counts.items())
    }


def main(out: Path, data_dirs: list[Path]) -> None:
    radius_m = PreprocessConfig().lane_search_radius_m
    benchmarks = {d.name: benchmark_counts(d, radius_m) for d in data_dirs}
    result = {"lane_search_radius_m": radius_m, "benchmarks": benchmarks}
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    main(Path(sys.argv[1]), [Path(a) for a in sys.argv[2:]])
