"""Logs per minute of ``graphsim annotate``: this process, a process pool, Ray with 1 and 2 workers.

``python -m graphsim.tools.bench.fleet_bench --logs 8 --frames 600`` writes ``--logs`` synthetic
logs of ``--frames`` frames (600 at 10 Hz: 60 s each), annotates them every way in one run,
``--rounds`` times interleaved, and prints JSON: per configuration the median wall time, logs per
minute and seconds per log, the speed-up of 2 Ray workers over 1, and Ray's overhead per log
against the single-process path (the same log annotated here and as one Ray task, back to back).
Ray's start-up and each worker's first model load are measured apart (a warm-up batch), not
charged to the logs. Every run writes its own folder, and all outputs are checked byte-identical.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from graphsim.runtime.apps.annotate_options import AnnotateOptions, Engine
from graphsim.runtime.apps.annotate_pool import annotate_many
from graphsim.runtime.io.mcap_log import LogWriter
from graphsim.tools.bench.machine import machine_info
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene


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


def _annotate(logs: list[Path], out: Path, options: AnnotateOptions, **kwargs: Any) -> float:
    """Wall seconds of one annotate run (every log redone)."""
    start = time.perf_counter()
    folder = f"{out}{os.sep}"  # a folder also for one log
    _, failures = annotate_many(logs, folder, options, show_progress=False, resume=False, **kwargs)
    wall_s = time.perf_counter() - start
    if failures:
        raise RuntimeError(f"benchmark logs failed: {failures}")
    return wall_s


def _rate(wall_s: list[float], logs: int) -> dict[str, float]:
    """Median wall time of a configuration's rounds as logs per minute and seconds per log."""
    median_s = statistics.median(wall_s)
    return {"wall_s": median_s, "logs_per_min": 60.0 * logs / median_s, "s_per_log": median_s / logs}


def run(logs_count: int, frames: int, pedestrians: int, objects: int, model: str | None, rounds: int) -> dict[str, Any]:
    """Every configuration on the same logs, interleaved round by round; see the module docstring.

    "Ray, 1 worker" submits one log at a time to a 2-CPU local Ray (so one task runs at a time);
    "Ray, 2 workers" submits them all. "Here" and "Ray, 1 worker" alternate log by log, so the
    overhead per log compares two runs of the same log a few seconds apart on the same load.
    """
    from graphsim.runtime.apps.fleet import ray_session

    options = AnnotateOptions(model_path=model)
    walls: dict[str, list[float]] = {
        k: [] for k in ("here_1_process", "pool_2_processes", "ray_1_worker", "ray_2_workers")
    }
    paired_overhead: list[float] = []
    with tempfile.TemporaryDirectory(prefix="graphsim-fleet-bench-") as tmp:
        root = Path(tmp)
        logs = write_logs(root / "in", logs_count, frames, pedestrians, objects)
        warmup = write_logs(root / "warmup", 4, 20, pedestrians, objects)
        start = time.perf_counter()
        with ray_session(None, 2):
            ray_start_s = time.perf_counter() - start
            _annotate(warmup[:1], root / "warm-here", options, workers=1)
            _annotate(warmup, root / "warm-ray", options, engine=Engine.RAY)  # both workers load the model
            for r in range(rounds):
                here_s, ray_s = 0.0, 0.0
                for log in logs:
                    a = _annotate([log], root / f"here{r}", options, workers=1)
                    b = _annotate([log], root / f"ray1-{r}", options, engine=Engine.RAY)
                    paired_overhead.append(b / a - 1.0)
                    here_s, ray_s = here_s + a, ray_s + b
                walls["here_1_process"].append(here_s)
                walls["ray_1_worker"].append(ray_s)
                walls["ray_2_workers"].append(_annotate(logs, root / f"ray2-{r}", options, engine=Engine.RAY))
                walls["pool_2_processes"].append(_annotate(logs, root / f"pool{r}", options, workers=2))
        reference = [(root / "here0" / p.name).read_bytes() for p in logs]
        folders = [f"{k}{r}" for r in range(rounds) for k in ("here", "ray1-", "ray2-", "pool")]
        identical = all([(root / f / p.name).read_bytes() for p in logs] == reference for f in folders)
    results = {k: _rate(v, logs_count) | {"rounds_wall_s": v} for k, v in walls.items()}
    one, two = results["ray_1_worker"], results["ray_2_workers"]
    return {
        "cpu": machine_info()["cpu_model"],
        "machine": machine_info(),
        "cpus": os.cpu_count(),
        "load_average_1min_at_end": os.getloadavg()[0],
        "logs": logs_count,
        "frames_per_log": frames,
        "log_duration_s": frames / 10.0,
        "pedestrians": pedestrians,
        "objects": objects,
        "rounds": rounds,
        "ray_start_s": ray_start_s,
        "results": results,
        "ray_speedup_2_over_1": two["logs_per_min"] / one["logs_per_min"],
        "pool_speedup_2_over_here": results["pool_2_processes"]["logs_per_min"]
        / results["here_1_process"]["logs_per_min"],
        "ray_overhead_per_log_median": statistics.median(paired_overhead),
        "ray_overhead_per_log_all": paired_overhead,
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
    parser.add_argument("--rounds", type=int, default=2, help="rounds of every configuration (default 2)")
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = parser.parse_args(argv)
    report = run(args.logs, args.frames, args.pedestrians, args.objects, args.model, args.rounds)
    text = json.dumps(report, indent=1)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
