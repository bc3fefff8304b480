"""Would splitting a frame's targets by node count pay? ``python -m graphsim.tools.bench.bucketing_bench``.

A frame's P targets are padded to the largest node count N among them, and the model's first
st-gcn layer (its three convolutions and the N x N aggregation) runs on every padded node; from
the second layer on only node 0 is computed, so padding costs nothing else. This bench runs
each frame of the runtime bench's scenes three ways, interleaved on the same inputs: one
session call (what :class:`~graphsim.runtime.inference.predictor.Predictor` does), and the targets sorted
by node count and cut into the 2 or 3 contiguous groups with the fewest padded node rows, one
call per group with N trimmed to the group's largest count. Outputs: thread CPU medians, the
padded node rows, and the max |Δp| of the split calls against the single call.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from graphsim.runtime.common.timing import percentiles
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.preprocessing.inputs import INPUT_NAMES
from graphsim.runtime.preprocessing.preprocessor import Preprocessor
from graphsim.runtime.preprocessing.tracks import frame_from_proto
from graphsim.tools.bench.machine import machine_info
from graphsim.tools.bench.preprocess_bench import SCENE_FRAMES
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene


def best_groups(node_counts: np.ndarray, groups: int) -> list[np.ndarray]:
    """The targets (indices) cut into ``groups`` contiguous runs of the count-sorted order that
    minimise the padded node rows sum(len(run) * max count in run); exhaustive (small P only)."""
    order = np.argsort(node_counts, kind="stable")
    counts = node_counts[order]
    n = len(counts)
    groups = min(groups, n)
    best: tuple[int, tuple[int, ...]] | None = None
    for cuts in itertools.combinations(range(1, n), groups - 1):
        bounds = (0, *cuts, n)
        rows = sum((bounds[i + 1] - bounds[i]) * int(counts[bounds[i + 1] - 1]) for i in range(groups))
        if best is None or rows < best[0]:
            best = (rows, bounds)
    assert best is not None
    return [order[best[1][i] : best[1][i + 1]] for i in range(groups)]


def trimmed_feeds(feeds: dict[str, np.ndarray], targets: np.ndarray, nodes: int) -> dict[str, np.ndarray]:
    """The feeds of ``targets`` only, padded to ``nodes`` instead of the frame's N (real nodes come first)."""
    return {
        "nodes": np.ascontiguousarray(feeds["nodes"][targets, :, :nodes]),
        "adjacency": np.ascontiguousarray(feeds["adjacency"][targets, :, :nodes, :nodes]),
        "node_mask": np.ascontiguousarray(feeds["node_mask"][targets, :nodes]),
        "ped_dynamics": feeds["ped_dynamics"][targets],
        "ego_dynamics": feeds["ego_dynamics"][targets],
    }


def bench_bucketing(
    model: str | None, targets: int, objects: int, frames: int = 24, repeats: int = 3, seed: int = 0
) -> dict[str, Any]:
    """The three ways on ``frames`` frames (``repeats`` rounds, interleaved), one intra-op thread.

    Returns:
        ``{"model_id", "targets", "objects", "frames", "machine", "calls": {"1" | "2" | "3":
        {"cpu_ms": {"median", "p99"}, "padded_node_rows_mean", "real_node_rows_mean",
        "max_abs_dp_vs_one_call"}}}``.
    """
    predictor = Predictor(model, intra_op_threads=1)
    pre = Preprocessor(grid_lane_map(), predictor.metadata.preprocess)
    window = predictor.metadata.preprocess.window_frames
    feeds_list: list[dict[str, np.ndarray]] = []
    scene = 0
    while len(feeds_list) < frames:
        scene_frames = [frame_from_proto(f) for f in synthetic_scene(targets, objects, SCENE_FRAMES, seed=seed + scene)]
        step = max(1, (SCENE_FRAMES - window) // 4)
        for start in range(0, SCENE_FRAMES - window + 1, step):
            if len(feeds_list) < frames:
                feeds_list.append(pre.prepare_frames(scene_frames[start : start + window]).feeds())
        scene += 1
    plans = []
    for feeds in feeds_list:
        counts = feeds["node_mask"].sum(axis=1).astype(int)
        one = [np.arange(len(counts))]
        plans.append({k: (one if k == 1 else best_groups(counts, k), counts) for k in (1, 2, 3)})
    session = predictor._session
    cpu_ms: dict[int, list[float]] = {1: [], 2: [], 3: []}
    max_dp = {1: 0.0, 2: 0.0, 3: 0.0}
    padded = {1: [], 2: [], 3: []}
    for _ in range(repeats):
        for feeds, plan in zip(feeds_list, plans, strict=True):
            reference = None
            for k, (groups, counts) in plan.items():
                n_max = feeds["node_mask"].shape[1]
                calls = [trimmed_feeds(feeds, g, n_max if k == 1 else int(counts[g].max())) for g in groups]
                c0 = time.thread_time()
                outs = [session.run(None, {n: c[n] for n in INPUT_NAMES})[0] for c in calls]
                cpu_ms[k].append((time.thread_time() - c0) * 1e3)
                probs = np.empty(len(counts), np.float32)
                for g, o in zip(groups, outs, strict=True):
                    probs[g] = o.reshape(-1)
                padded[k].append(sum(len(g) * c["node_mask"].shape[1] for g, c in zip(groups, calls, strict=True)))
                if reference is None:
                    reference = probs
                max_dp[k] = max(max_dp[k], float(np.abs(probs - reference).max()))
    real = float(np.mean([plan[1][1].sum() for plan in plans]))
    return {
        "model_id": predictor.model_id,
        "targets": targets,
        "objects": objects,
        "frames": len(feeds_list),
        "repeats": repeats,
        "machine": machine_info(),
        "calls": {
            str(k): {
                "cpu_ms": percentiles(cpu_ms[k]).to_dict(),
                "padded_node_rows_mean": float(np.mean(padded[k])),
                "real_node_rows_mean": real,
                "max_abs_dp_vs_one_call": max_dp[k],
            }
            for k in (1, 2, 3)
        },
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Print the JSON of :func:`bench_bucketing`."""
    parser = argparse.ArgumentParser(prog="python -m graphsim.tools.bench.bucketing_bench", description=__doc__)
    parser.add_argument("--model", default=None, help="ONNX file or shipped model name (default, default-int8)")
    parser.add_argument("--targets", type=int, default=20)
    parser.add_argument("--objects", type=int, default=100)
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    print(json.dumps(bench_bucketing(args.model, args.targets, args.objects, args.frames, args.repeats), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
