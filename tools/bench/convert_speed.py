"""Conversion-time benchmark of an Argoverse 2 log: ``python -m graphsim.tools.bench.convert_speed LOG_DIR``.

Times each stage of one log's conversion (feather -> city-frame tracks, map archive -> lane
map, derived labels, mcap write) over several repeats and prints the medians as JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from graphsim.runtime.proto import pb
from graphsim.tools.convert.av2 import Av2Config, find_logs, log_tracks
from graphsim.tools.convert.av2_map import find_map_file, read_av2_map
from graphsim.tools.convert.output import ConvertedLog, write_log
from graphsim.tools.convert.pipeline import label_log
from graphsim.tools.dataset.labeling import LabelConfig


def _timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    start = time.perf_counter()
    result = fn()
    return result, (time.perf_counter() - start) * 1e3


def bench_log(log_dir: Path, repeats: int) -> dict[str, Any]:
    """Median and minimum stage times (ms) of converting one log ``repeats`` times."""
    config = Av2Config()
    stages: dict[str, list[float]] = {"tracks_ms": [], "map_ms": [], "labels_ms": [], "write_ms": [], "total_ms": []}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            tracks, t_tracks = _timed(lambda: log_tracks(log_dir, config))
            lane_map, t_map = _timed(lambda: read_av2_map(find_map_file(log_dir), config.map_resolution_m))
            labels, t_labels = _timed(lambda: label_log(tracks, lane_map, LabelConfig()))  # noqa: B023
            crossing_labels = pb.CrossingLabels(pedestrians=labels)
            log = ConvertedLog(log_dir.name, "bench", tracks, lane_map, crossing_labels, "derived")
            _, t_write = _timed(lambda: write_log(Path(tmp) / "bench.mcap", log, {}))  # noqa: B023
            for key, value in zip(stages, (t_tracks, t_map, t_labels, t_write), strict=False):
                stages[key].append(value)
            stages["total_ms"].append(t_tracks + t_map + t_labels + t_write)
    return {
        "log": log_dir.name,
        "frames": tracks.ego.num_frames,
        "boxes": int(tracks.objects.frame_index.size),
        "repeats": repeats,
        "median": {k: round(statistics.median(v), 2) for k, v in stages.items()},
        "min": {k: round(min(v), 2) for k, v in stages.items()},
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Print one JSON line per log."""
    parser = argparse.ArgumentParser(prog="python -m graphsim.tools.bench.convert_speed", description=__doc__)
    parser.add_argument("src", type=Path, help="an AV2 log folder or a folder of log folders")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    for log_dir in find_logs(args.src):
        print(json.dumps(bench_log(log_dir, args.repeats)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
