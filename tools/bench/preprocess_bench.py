"""``graphsim bench preprocess``: Graph-SIM preprocessing latency per window, single thread.

For each (targets P, objects N) case, windows of T frames are cut (sliding, stride 1) from
short synthetic scenes on the grid lane map (:mod:`graphsim.tools.bench.scenes`) and each is
prepared with :class:`~graphsim.runtime.preprocessing.preprocessor.Preprocessor` for all its P pedestrians.
Only ``prepare`` is timed (wall and thread CPU time); frames and windows are built beforehand.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from tqdm import tqdm

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.common.timing import percentiles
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
        times_ms = np.empty(len(wins))
        cpu_ms = np.empty(len(wins))
        nodes = np.empty(len(wins))
        for i, window in enumerate(tqdm(wins, desc=f"preprocess P={p} N={n}", disable=not show_progress)):
            c0, t0 = time.thread_time(), time.perf_counter()
            inputs = pre.prepare(window)
            times_ms[i] = (time.perf_counter() - t0) * 1e3
            cpu_ms[i] = (time.thread_time() - c0) * 1e3
            if inputs.num_targets != p:
                raise GraphsimInputError(f"case ({p}, {n}): window {i} gave {inputs.num_targets} targets, expected {p}")
            nodes[i] = inputs.node_mask.sum(axis=1).mean()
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
