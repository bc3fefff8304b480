"""Frame cost of several models, interleaved frame by frame: ``python -m graphsim.tools.bench.frame_compare``.

``graphsim bench runtime`` times one model per process; on a machine whose speed drifts within
seconds (a shared VM) two such runs can differ by more than the models do. Here every model gets its
own :class:`~graphsim.runtime.inference.state.VehicleState` and each serialised frame of the same
synthetic scenes goes through all of them in turn (the order rotated every frame), so each model's
frames are timed in the same moments and the per-frame ratios to the first model cancel the drift.
Thread CPU time of ``update_bytes``, one onnxruntime thread; JSON on stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.common.timing import percentiles
from graphsim.runtime.inference.predictor import Predictor
from graphsim.tools.bench.machine import machine_info
from graphsim.tools.bench.runtime_bench import interleaved_frames


def compare_frames(
    models: Sequence[str],
    targets: int = 20,
    objects: int = 100,
    frames: int = 300,
    seed: int = 0,
    show_progress: bool = True,
) -> dict[str, Any]:
    """Per-frame thread CPU time of ``update_bytes`` for each model on the same frames, interleaved.

    Args:
        models: Model paths or shipped names (at least one); the first is the reference of the ratios.
        targets, objects: The case, as ``graphsim bench runtime --cases PxN``.
        frames: Timed frames per model (frames before the first full window are not timed).
        seed: Seed of the first synthetic scene (scene k uses ``seed + k``).

    Returns:
        ``{"targets", "objects", "frames", "models": [{"model", "model_id", "total_cpu_ms": {median, p99},
        "prepare_ms", "inference_ms": {median, p99} (wall), "ratio_to_first": {"median_of_frame_ratios",
        "ratio_of_medians"} (of total_cpu_ms)}], "machine"}``.

    Raises:
        GraphsimInputError: No model, ``frames`` < 1, or a timed frame that did not predict all targets.
    """
    if not models:
        raise GraphsimInputError("frame_compare: give at least one model")
    if frames < 1:
        raise GraphsimInputError(f"frame_compare: frames must be >= 1, got {frames}")
    predictors = [Predictor(m) for m in models]
    cpu = np.zeros((len(models), frames))
    prep = np.zeros_like(cpu)
    infer = np.zeros_like(cpu)
    timed = interleaved_frames(predictors, targets, objects, frames, seed, "frames", show_progress)
    for done, per_model in enumerate(timed):
        for k, (state, c_ms) in enumerate(per_model):
            cpu[k, done] = c_ms
            prep[k, done] = state.last_timing.preprocess_ms - state.last_window_ms
            infer[k, done] = state.last_timing.inference_ms
    rows = []
    for k, (name, predictor) in enumerate(zip(models, predictors, strict=True)):
        rows.append(
            {
                "model": name,
                "model_id": predictor.model_id,
                "total_cpu_ms": percentiles(cpu[k]).to_dict(),
                "prepare_ms": percentiles(prep[k]).to_dict(),
                "inference_ms": percentiles(infer[k]).to_dict(),
                "ratio_to_first": {
                    "median_of_frame_ratios": float(np.median(cpu[k] / cpu[0])),
                    "ratio_of_medians": float(np.median(cpu[k]) / np.median(cpu[0])),
                },
            }
        )
    return {"targets": targets, "objects": objects, "frames": frames, "models": rows, "machine": machine_info()}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m graphsim.tools.bench.frame_compare", description=__doc__.split("\n")[0]
    )
    parser.add_argument(
        "--models", nargs="+", required=True, help="model paths or shipped names; the first is the reference"
    )
    parser.add_argument("--case", default="20x100", help="PxN: targets x objects (default 20x100)")
    parser.add_argument("--frames", type=int, default=300, help="timed frames per model")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    try:
        targets, objects = (int(v) for v in args.case.lower().split("x"))
    except ValueError:
        print(f"error: --case must be PxN, got '{args.case}'", file=sys.stderr)
        return 2
    try:
        result = compare_frames(args.models, targets, objects, args.frames, args.seed, not args.no_progress)
    except GraphsimInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
