"""``graphsim bench preprocess``: Graph-SIM preprocessing latency per window, single thread.

For each (targets P, objects N) case, windows of T frames are cut (sliding, stride 1) from
short synthetic scenes on the grid lane map (:mod:`graphsim.tools.bench.scenes`) and each is
prepared with :class:`~graphsim.runtime.preprocessing.preprocessor.Preprocessor` for all its P pedestrians.
Only ``prepare`` is timed (wall and thread CPU time); frames and windows are built beforehand.

``--log`` times recorded logs instead, each on its own lane map (:func:`bench_preprocess_logs`): the
synthetic grid is a few blocks, while a real city's map has thousands of lanes and polygons, and the
map queries' cost grows with it.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.common.timing import percentiles
from graphsim.runtime.io.mcap_log import iter_tracks, load_map
from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.runtime.preprocessing.preprocessor import Preprocessor
from graphsim.runtime.preprocessing.tracks import Window, frame_from_proto, window_from_frames
from graphsim.tools.bench.machine import machine_info
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene

CASES: tuple[tuple[int, int], ...] = ((1, 10), (10, 50), (20, 100), (50, 300))
SCENE_FRAMES = 48  # 4.8 s scenes keep every object near the ego; many scenes give the windows


def scene_windows(targets: int, objects: int, windows: int, window_frames: int, seed: int = 0) -> list[Window]:
    """``windows`` T-frame windows from as many synthetic scenes as needed.

    Args:
        targets: Pedestrians per frame (all are targets).
        objects: Objects per frame besides the ego.
        windows: Number of windows.
        window_frames: T.
        seed: Seed of the first scene (scene k uses ``seed + k``).
    """
    per_scene = SCENE_FRAMES - window_frames + 1
    out: list[Window] = []
    scene = 0
    while len(out) < windows:
        frames = [frame_from_proto(m) for m in synthetic_scene(targets, objects, SCENE_FRAMES, seed=seed + scene)]
        for start in range(min(per_scene, windows - len(out))):
            out.append(window_from_frames(frames[start : start + window_frames]))
        scene += 1
    return out


def time_prepare(
    pre: Preprocessor, windows: Sequence[Window], desc: str, show_progress: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(wall ms, thread CPU ms, targets, mean nodes per target) of ``pre.prepare`` on each window, (W,) each."""
    times_ms, cpu_ms = np.empty(len(windows)), np.empty(len(windows))
    targets, nodes = np.empty(len(windows)), np.empty(len(windows))
    for i, window in enumerate(tqdm(windows, desc=desc, disable=not show_progress)):
        c0, t0 = time.thread_time(), time.perf_counter()
        inputs = pre.prepare(window)
        times_ms[i] = (time.perf_counter() - t0) * 1e3
        cpu_ms[i] = (time.thread_time() - c0) * 1e3
        targets[i] = inputs.num_targets
        nodes[i] = inputs.node_mask.sum(axis=1).mean() if inputs.num_targets else 0.0
    return times_ms, cpu_ms, targets, nodes


def bench_preprocess(
    cases: Sequence[tuple[int, int]] = CASES,
    windows: int = 1000,
    seed: int = 0,
    config: PreprocessConfig | None = None,
    show_progress: bool = True,
    config_source: str = "PreprocessConfig()",
) -> dict[str, Any]:
    """Time ``Preprocessor.prepare`` on ``windows`` windows per case.

    Args:
        cases: (targets P, objects N) per case.
        windows: Windows per case.
        seed: Seed of the first scene.
        config: The preprocessing (``None``: ``PreprocessConfig()``; ``graphsim bench preprocess
            --model M`` passes M's, which the runtime frame of M runs).
        show_progress: Progress bars.
        config_source: Where ``config`` came from, copied into the result.

    Returns:
        ``{"windows": .., "seed": .., "config_source": .., "machine": {...} (CPU, ISA flags, versions:
        :func:`~graphsim.tools.bench.machine.machine_info`), "cases": [{"targets", "objects",
        "nodes_mean", "preprocess_ms": {"median", "p99"}, "preprocess_cpu_ms": {...}, "mean_ms"}]}``;
        ``*_cpu_ms`` is this thread's CPU time, which other processes on a shared machine inflate
        far less than wall time.

    Raises:
        GraphsimInputError: A window did not yield exactly P targets (the scene is broken).
    """
    config = config or PreprocessConfig()
    pre = Preprocessor(grid_lane_map(), config)
    results = []
    for p, n in cases:
        wins = scene_windows(p, n, windows, config.window_frames, seed=seed)
        times_ms, cpu_ms, targets, nodes = time_prepare(pre, wins, f"preprocess P={p} N={n}", show_progress)
        if (targets != p).any():
            i = int(np.flatnonzero(targets != p)[0])
            raise GraphsimInputError(f"case ({p}, {n}): window {i} gave {int(targets[i])} targets, expected {p}")
        results.append(
            {
                "targets": p,
                "objects": n,
                "windows": len(wins),
                "nodes_mean": float(nodes.mean()),
                "preprocess_ms": percentiles(times_ms).to_dict(),
                "preprocess_cpu_ms": percentiles(cpu_ms).to_dict(),
                "mean_ms": float(times_ms.mean()),
            }
        )
    return {
        "windows": windows,
        "seed": seed,
        "config_source": config_source,
        "machine": machine_info(),
        "cases": results,
    }


def log_windows(pre: Preprocessor, path: str | Path, windows: int) -> list[Window]:
    """The first ``windows`` T-frame windows (sliding, stride 1) of the log at ``path`` with at least
    one target pedestrian; at the log's frame rate, so each is a frame ``graphsim annotate`` answers.

    Raises:
        GraphsimInputError: The log has no such window.
    """
    frames = [frame_from_proto(m) for m in iter_tracks(path)]
    t = pre.config.window_frames
    out: list[Window] = []
    for start in range(len(frames) - t + 1):
        window = window_from_frames(frames[start : start + t])
        if pre.select_targets(window, None).size:
            out.append(window)
            if len(out) == windows:
                break
    if not out:
        raise GraphsimInputError(f"{path}: no {t}-frame window with a target pedestrian ({len(frames)} frames)")
    return out


def bench_preprocess_logs(
    logs: Sequence[str | Path],
    windows: int = 1000,
    config: PreprocessConfig | None = None,
    show_progress: bool = True,
    config_source: str = "PreprocessConfig()",
) -> dict[str, Any]:
    """Time ``Preprocessor.prepare`` on up to ``windows`` windows of each recorded log, on its own map.

    Returns:
        As :func:`bench_preprocess`, with one case per log: ``{"log", "lanes", "drivable_polygons",
        "crosswalks", "build_s"`` (the ``Preprocessor``'s construction on the map: lane index, corridors,
        map context), ``"windows", "targets"`` and ``"objects"`` (means per window: pedestrians answered,
        tracks besides the ego), ``"nodes_mean", "preprocess_ms", "preprocess_cpu_ms", "mean_ms",
        "cpu_ms_per_target"}`` (the median CPU ms over the mean targets).

    Raises:
        GraphsimInputError: A log is unreadable, has no map or no window with a target.
    """
    config = config or PreprocessConfig()
    results = []
    for path in logs:
        lane_map = load_map(path)
        t0 = time.perf_counter()
        pre = Preprocessor(lane_map, config)
        build_s = time.perf_counter() - t0
        wins = log_windows(pre, path, windows)
        times_ms, cpu_ms, targets, nodes = time_prepare(pre, wins, f"preprocess {Path(path).name}", show_progress)
        cpu = percentiles(cpu_ms)
        results.append(
            {
                "log": str(path),
                "lanes": len(lane_map.lanes),
                "drivable_polygons": len(lane_map.drivable_areas),
                "crosswalks": len(lane_map.crosswalks),
                "build_s": build_s,
                "windows": len(wins),
                "targets": float(targets.mean()),
                "objects": float(np.mean([len(w.track_ids) - 1 for w in wins])),
                "nodes_mean": float(nodes.mean()),
                "preprocess_ms": percentiles(times_ms).to_dict(),
                "preprocess_cpu_ms": cpu.to_dict(),
                "mean_ms": float(times_ms.mean()),
                "cpu_ms_per_target": cpu.median / float(targets.mean()),
            }
        )
    return {
        "windows": windows,
        "config_source": config_source,
        "machine": machine_info(),
        "cases": results,
    }
