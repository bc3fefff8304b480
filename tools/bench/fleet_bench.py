"""Logs per minute of ``graphsim annotate``: this process, a process pool, Ray with 1 and 2 workers.

``python -m graphsim.tools.bench.fleet_bench --logs 8 --frames 600`` writes ``--logs`` synthetic
logs of ``--frames`` frames (600 at 10 Hz: 60 s each), annotates them every way in one run and
prints JSON: per configuration the wall time, logs per minute and seconds per log, the speed-up
of 2 Ray workers over 1, and Ray's overhead per log against the single-process path (a 1-worker
Ray run against this process, both one log at a time on one core). Ray's start-up and each
worker's first model load are measured apart (a warm-up batch), not charged to the logs. Every
configuration writes its own folder, and all outputs are checked byte-identical.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

from graphsim.runtime.annotate import AnnotateOptions, Engine, annotate_many
from graphsim.runtime.logio import LogWriter
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else the platform's processor string."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def write_logs(folder: Path, count: int, frames: int, pedestrians: int, objects: int) -> list[Path]:
    """``count`` synthetic logs of ``frames`` frames each (seed = index)."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(count):
        scene = synthetic_scene(pedestrians, objects, frames, seed=i)
        path = folder / f"log{i:03d}.mcap"
        with LogWriter(path) as w:
            w.write_map(grid_lane_map(), scene[0].timestamp_ns)
            for msg in scene:
                w.write_tracks(msg)
        paths.append(path)
    return paths


def _timed(logs: list[Path], out: Path, options: AnnotateOptions, **kwargs: Any) -> dict[str, float]:
    start = time.perf_counter()
    summary, failures = annotate_many(logs, out, options, show_progress=False, resume=False, **kwargs)
    wall_s = time.perf_counter() - start
    if failures:
        raise RuntimeError(f"benchmark logs failed: {failures}")
    return {
        "wall_s": wall_s,
        "logs_per_min": 60.0 * len(logs) / wall_s,
        "s_per_log": wall_s / len(logs),
        "frames": summary.frames,
    }


def _ray_run(
    workers: int, logs: list[Path], warmup: list[Path], root: Path, options: AnnotateOptions
) -> dict[str, float]:
    from graphsim.runtime.fleet import ray_session

    start = time.perf_counter()
    with ray_session(None, workers):
        started_s = time.perf_counter() - start
        # One warm-up log per worker: worker processes start and load the model once.
        annotate_many(warmup[:workers], root / f"warm{workers}", options, engine=Engine.RAY, show_progress=False)
        warm_s = time.perf_counter() - start - started_s
        result = _timed(logs, root / f"ray{workers}", options, engine=Engine.RAY)
    return result | {"ray_start_s": started_s, "warmup_s": warm_s}


def run(logs_count: int, frames: int, pedestrians: int, objects: int, model: str | None) -> dict[str, Any]:
    """Run every configuration on the same logs; see the module docstring."""
    options = AnnotateOptions(model_path=model)
    with tempfile.TemporaryDirectory(prefix="graphsim-fleet-bench-") as tmp:
        root = Path(tmp)
        logs = write_logs(root / "in", logs_count, frames, pedestrians, objects)
        warmup = write_logs(root / "warmup", 2, 20, pedestrians, objects)
        annotate_many(warmup[:1], root / "warm-here", options, show_progress=False)  # model file into the page cache
        results = {
            "here_1_process": _timed(logs, root / "here", options, workers=1),
            "pool_2_processes": _timed(logs, root / "pool", options, workers=2),
            "ray_1_worker": _ray_run(1, logs, warmup, root, options),
            "ray_2_workers": _ray_run(2, logs, warmup, root, options),
        }
        reference = [(root / "here" / p.name).read_bytes() for p in logs]
        identical = all(
            [(root / folder / p.name).read_bytes() for p in logs] == reference for folder in ("pool", "ray1", "ray2")
        )
    one, two, here = results["ray_1_worker"], results["ray_2_workers"], results["here_1_process"]
    return {
        "cpu": cpu_name(),
        "cpus": os.cpu_count(),
        "logs": logs_count,
        "frames_per_log": frames,
        "log_duration_s": frames / 10.0,
        "pedestrians": pedestrians,
        "objects": objects,
        "results": results,
        "ray_speedup_2_over_1": two["logs_per_min"] / one["logs_per_min"],
        "ray_overhead_per_log": one["s_per_log"] / here["s_per_log"] - 1.0,
        "ray_overhead_s_per_log": one["s_per_log"] - here["s_per_log"],
        "outputs_byte_identical": identical,
    }


def main(argv: list[str] | None = None) -> int:
    """Entry point: print the JSON report (and write it to ``--out`` when given)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=8, help="logs per configuration (default 8)")
    parser.add_argument("--frames", type=int, default=600, help="frames per log at 10 Hz (default 600: 60 s)")
    parser.add_argument("--pedestrians", type=int, default=6, help="pedestrians per frame (default 6)")
    parser.add_argument("--objects", type=int, default=30, help="objects per frame (default 30)")
    parser.add_argument("--model", default=None, help="ONNX file or shipped model name (default: shipped default)")
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = parser.parse_args(argv)
    report = run(args.logs, args.frames, args.pedestrians, args.objects, args.model)
    text = json.dumps(report, indent=1)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
