"""Does the stream's cross-vehicle batch save CPU? ``python -m graphsim.tools.bench.batching_bench``.

``graphsim-stream --batch-inference`` runs the frames of one round in one onnxruntime call
(:func:`~graphsim.runtime.inference.batching.predict_together`: the frames' targets concatenated,
padded to the largest node count). This bench prepares ``vehicles`` frames of the runtime bench's
scenes (one per vehicle, each with a full window) and times their inference both ways,
interleaved on the same inputs: one call per frame (the stream's default) and one call for all
(concatenation included). Outputs: thread CPU medians per round, their ratio, and the max |Δp|
of the batched call against the per-frame calls.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.common.timing import percentiles
from graphsim.runtime.inference.batching import predict_together
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.inference.state import VehicleState
from graphsim.runtime.preprocessing.inputs import GraphInputs
from graphsim.tools.bench.machine import machine_info
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene

_WINDOW_FRAMES = 12  # frames fed before the timed one: every pedestrian has a full window


def round_inputs(predictor: Predictor, vehicles: int, pedestrians: int, objects: int) -> list[GraphInputs]:
    """One prepared frame per vehicle (its own seeded scene), as a round of the stream holds them."""
    out = []
    for seed in range(vehicles):
        state = VehicleState(predictor, grid_lane_map())
        for m in synthetic_scene(pedestrians, objects, _WINDOW_FRAMES, seed=seed):
            accepted = state.accept_bytes(m.SerializeToString())
        inputs = state.prepare(accepted)
        if inputs is None:
            raise GraphsimInputError(f"vehicle {seed}'s frame has no targets after {_WINDOW_FRAMES} frames")
        out.append(inputs)
    return out


def _thread_cpu_ms(fn: Callable[[], Any]) -> float:
    start = time.thread_time_ns()
    fn()
    return (time.thread_time_ns() - start) / 1e6


def bench_batching(
    model: str | None, vehicles: int = 4, pedestrians: int = 20, objects: int = 100, repeats: int = 40
) -> dict[str, Any]:
    """Per-frame calls against one batched call over a round of ``vehicles`` frames (see the module docstring)."""
    predictor = Predictor(model, intra_op_threads=1)
    parts = round_inputs(predictor, vehicles, pedestrians, objects)
    separate = [predict_together(predictor, [p])[0] for p in parts]
    together = predict_together(predictor, parts)
    per_frame_ms, batched_ms = [], []
    for _ in range(repeats):
        per_frame_ms.append(_thread_cpu_ms(lambda: [predict_together(predictor, [p]) for p in parts]))
        batched_ms.append(_thread_cpu_ms(lambda: predict_together(predictor, parts)))
    per_frame, batched = percentiles(per_frame_ms).median, percentiles(batched_ms).median
    return {
        "vehicles": vehicles,
        "pedestrians": pedestrians,
        "objects": objects,
        "targets": [p.num_targets for p in parts],
        "repeats": repeats,
        "round_cpu_ms_median": {"per_frame_calls": per_frame, "one_batched_call": batched},
        "batched_over_per_frame": batched / per_frame,
        "max_abs_dp_batched_vs_per_frame": float(
            max(np.abs(a - b).max() for a, b in zip(separate, together, strict=True))
        ),
        "machine": machine_info(),
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Print the JSON of :func:`bench_batching`."""
    parser = argparse.ArgumentParser(prog="python -m graphsim.tools.bench.batching_bench", description=__doc__)
    parser.add_argument("--model", help="ONNX file or shipped model name (default: the shipped default)")
    parser.add_argument("--vehicles", type=int, default=4, help="frames in the round (a worker's 4 of 8)")
    parser.add_argument("--pedestrians", type=int, default=20)
    parser.add_argument("--objects", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=40)
    args = parser.parse_args(argv)
    result = bench_batching(args.model, args.vehicles, args.pedestrians, args.objects, args.repeats)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
