"""Session options and model variants on real frame inputs: ``python -m graphsim.tools.bench.session_bench``.

Runtime-bench frames ((20, 100) by default, the synthetic scenes of :mod:`graphsim.tools.bench.scenes`)
are prepared once with the model's preprocessing; then every variant runs every frame, interleaved
(the variants' order rotates from frame to frame, so each sees the same load), one intra-op thread.
Variants: the predictor's own options (:func:`~graphsim.runtime.inference.predictor.session_options`,
"shipped"), the same again (a control: the spread between two identical sessions), and one
alternative option each (:data:`OPTION_VARIANTS`); with ``--compare M.onnx ...`` other models of the
same inputs (e.g. int8 exports of the model) on the shipped options. Prints JSON: thread CPU
median of a session run per variant, its ratio to "shipped", and the max |Δp| against it. With
``--profile``, onnxruntime's per-node profile of the model and of each ``--compare`` model
instead (interleaved too): kernel time per run by op type.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from graphsim.runtime.common.allocator import keep_heap_memory
from graphsim.runtime.inference.predictor import Predictor, resolve_model_path, session_options
from graphsim.runtime.preprocessing.inputs import INPUT_NAMES, OUTPUT_NAME
from graphsim.runtime.preprocessing.preprocessor import Preprocessor
from graphsim.runtime.preprocessing.tracks import frame_from_proto
from graphsim.tools.bench.machine import machine_info
from graphsim.tools.bench.preprocess_bench import SCENE_FRAMES
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene

Feeds = dict[str, np.ndarray]


def _set(name: str, value: Any) -> Callable[[ort.SessionOptions], None]:
    return lambda options: setattr(options, name, value)


def _entry(key: str, value: str) -> Callable[[ort.SessionOptions], None]:
    return lambda options: options.add_session_config_entry(key, value)


# One alternative to the shipped options each.
OPTION_VARIANTS: dict[str, Callable[[ort.SessionOptions], None]] = {
    "ORT_ENABLE_EXTENDED": _set("graph_optimization_level", ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED),
    "memory pattern off": _set("enable_mem_pattern", False),
    "CPU arena off": _set("enable_cpu_mem_arena", False),
    "no spinning": _entry("session.intra_op.allow_spinning", "0"),
    "denormals as zero": _entry("session.set_denormal_as_zero", "1"),
}


def frame_feeds(model: str | None, targets: int, objects: int, frames: int, seed: int = 0) -> list[Feeds]:
    """``frames`` frames' model inputs: every window of consecutive scenes, prepared as the runtime does."""
    config = Predictor(model).metadata.preprocess
    pre = Preprocessor(grid_lane_map(), config)
    out: list[Feeds] = []
    scene = 0
    while len(out) < frames:
        scene_frames = [frame_from_proto(f) for f in synthetic_scene(targets, objects, SCENE_FRAMES, seed=seed + scene)]
        for start in range(SCENE_FRAMES - config.window_frames + 1):
            if len(out) < frames:
                out.append(pre.prepare_frames(scene_frames[start : start + config.window_frames]).feeds())
        scene += 1
    return out


def _session(path: Path, alter: Callable[[ort.SessionOptions], None] | None = None) -> ort.InferenceSession:
    options = session_options(1)
    if alter is not None:
        alter(options)
    return ort.InferenceSession(str(path), sess_options=options, providers=["CPUExecutionProvider"])


def time_sessions(sessions: dict[str, ort.InferenceSession], feeds: list[Feeds], repeats: int) -> dict[str, Any]:
    """Thread CPU median of one run per session (interleaved, rotating order), ratio and max |Δp| to the first."""
    names = list(sessions)
    cpu_ns: dict[str, list[int]] = {k: [] for k in names}
    max_dp = dict.fromkeys(names, 0.0)
    for r in range(repeats):
        for i, feed in enumerate(feeds):
            k0 = (i + r) % len(names)
            probs = {}
            for name in names[k0:] + names[:k0]:
                inputs = {n: feed[n] for n in INPUT_NAMES}
                c0 = time.thread_time_ns()
                probs[name] = sessions[name].run([OUTPUT_NAME], inputs)[0]
                cpu_ns[name].append(time.thread_time_ns() - c0)
            for name in names:
                max_dp[name] = max(max_dp[name], float(np.abs(probs[name] - probs[names[0]]).max()))
    base = float(np.median(cpu_ns[names[0]]))
    return {
        name: {
            "cpu_ms_median": float(np.median(cpu_ns[name])) / 1e6,
            "vs_first": float(np.median(cpu_ns[name])) / base,
            "max_abs_dp_vs_first": max_dp[name],
        }
        for name in names
    }


def profile_ops(paths: dict[str, Path], feeds: list[Feeds], warmup: int = 5) -> dict[str, Any]:
    """onnxruntime's node profile of each model over ``feeds`` (interleaved): kernel µs per run by op type."""
    with tempfile.TemporaryDirectory(prefix="graphsim-profile-") as tmp:
        sessions = {}
        for k, (name, path) in enumerate(paths.items()):
            options = session_options(1)
            options.enable_profiling = True
            options.profile_file_prefix = str(Path(tmp) / f"model{k}")
            sessions[name] = ort.InferenceSession(str(path), sess_options=options, providers=["CPUExecutionProvider"])
        names = list(sessions)
        warmup = min(warmup, len(feeds))
        for i, feed in enumerate(feeds[:warmup] + feeds):
            for name in names if i % 2 else names[::-1]:
                sessions[name].run([OUTPUT_NAME], {n: feed[n] for n in INPUT_NAMES})
        out = {}
        for name in names:
            events = json.loads(Path(sessions[name].end_profiling()).read_text())
            runs = [e for e in events if e.get("cat") == "Session" and e["name"] == "model_run"][warmup:]
            by_op: dict[str, float] = collections.defaultdict(float)
            for e in events:
                if e.get("cat") == "Node" and e["name"].endswith("_kernel_time") and e["ts"] >= runs[0]["ts"]:
                    by_op[e["args"]["op_name"]] += e["dur"] / len(runs)
            total = sum(by_op.values())
            ranked = sorted(by_op.items(), key=lambda kv: -kv[1])
            out[name] = {
                "runs": len(runs),
                "run_us_median": float(np.median([e["dur"] for e in runs])),
                "kernel_us_per_run": total,
                "by_op_type": {op: {"us_per_run": us, "share": us / total} for op, us in ranked},
            }
    return out


def bench_sessions(
    model: str | None,
    compare: Sequence[str] = (),
    targets: int = 20,
    objects: int = 100,
    frames: int = 60,
    repeats: int = 3,
    profile: bool = False,
) -> dict[str, Any]:
    """See the module docstring. Returns ``{"model", "frames", "repeats", "machine", "load_average",
    "variants": {name: {"cpu_ms_median", "vs_first", "max_abs_dp_vs_first"}}}``, with ``profile``
    ``"profile": {model: {"runs", "run_us_median", "kernel_us_per_run", "by_op_type"}}`` instead of
    ``"variants"``."""
    path = resolve_model_path(model)
    feeds = frame_feeds(model, targets, objects, frames)
    out: dict[str, Any] = {"model": str(path), "targets": targets, "objects": objects, "frames": len(feeds)}
    out["repeats"] = 1 if profile else repeats
    out["machine"] = machine_info()
    paths = {path.name: path, **{Path(m).name: resolve_model_path(m) for m in compare}}
    if profile:
        out["profile"] = profile_ops(paths, feeds)
    else:
        sessions = {"shipped": _session(path), "shipped again": _session(path)}
        sessions.update({name: _session(path, alter) for name, alter in OPTION_VARIANTS.items()})
        sessions.update({name: _session(p) for name, p in list(paths.items())[1:]})
        out["variants"] = time_sessions(sessions, feeds, repeats)
    out["load_average"] = os.getloadavg()
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Print the JSON of :func:`bench_sessions`."""
    parser = argparse.ArgumentParser(prog="python -m graphsim.tools.bench.session_bench", description=__doc__)
    parser.add_argument("--model", default=None, help="ONNX file or shipped model name (default, default-int8)")
    parser.add_argument("--compare", nargs="*", default=[], help="other models of the same inputs")
    parser.add_argument("--targets", type=int, default=20)
    parser.add_argument("--objects", type=int, default=100)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--profile", action="store_true", help="per-op profile instead of the option variants")
    args = parser.parse_args(argv)
    keep_heap_memory()  # as the CLIs: no page faults for the freed inputs and outputs
    result = bench_sessions(
        args.model, args.compare, args.targets, args.objects, args.frames, args.repeats, profile=args.profile
    )
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
