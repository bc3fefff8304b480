"""``graphsim bench runtime``: per-frame latency of the deployed runtime, single thread.

Per (targets P, objects N) case, serialised ``TrackedObjects`` frames of short synthetic
scenes (:mod:`graphsim.tools.bench.scenes`, 10 Hz) go through
:meth:`~graphsim.runtime.inference.state.VehicleState.update_bytes` exactly as ``graphsim-stream``
runs them: decode (protobuf parse, validation, history), preprocess (resampling and window
assembly, reported as "window", then graph features, "prepare"), inference (onnxruntime) and
encode (``CrossingPredictions`` serialised). Frames before a pedestrian's first full window are
not timed. The same inputs then run through the model in torch eager (a second pass), for the
ratio. Also measured: ``graphsim annotate`` throughput on the bundled demo log and, through
``graphsim-stream`` over zenoh on loopback, publish → prediction received latency at 10 Hz.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.common.timing import STAGES, TimingStats, percentiles
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.inference.state import VehicleState
from graphsim.runtime.preprocessing.inputs import GraphInputs
from graphsim.tools.bench.machine import machine_info
from graphsim.tools.bench.preprocess_bench import CASES, SCENE_FRAMES
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene


class TorchEager:
    """The model in torch eager mode, one thread, for the ONNX-vs-torch ratio.

    Args:
        predictor: The ONNX model whose architecture is rebuilt (``model_config`` metadata).
        checkpoint: A training run / checkpoint of the same model; without it the
            architecture is built with seeded random weights (latency does not depend on the
            weights' values).
    """

    def __init__(self, predictor: Predictor, checkpoint: str | Path | None = None) -> None:
        from graphsim.runtime.common.errors import require_extra

        require_extra("torch", "train")
        import torch

        torch.set_num_threads(1)
        self._torch = torch
        if checkpoint is not None:
            from graphsim.train.fit.checkpoint import load_checkpoint

            self.model, _ = load_checkpoint(checkpoint)
            self.source = f"checkpoint {checkpoint}"
        else:
            from graphsim.train.models.config import stored_model_config
            from graphsim.train.models.registry import build_model

            if not predictor.metadata.model_config:
                raise GraphsimInputError(f"{predictor.model_path}: no model_config metadata to rebuild the model")
            torch.manual_seed(0)
            meta = predictor.metadata
            self.model = build_model(stored_model_config(meta.model_config, meta.preprocess), meta.preprocess).eval()
            self.source = f"architecture of {predictor.model_path.name}, seeded random weights"

    def predict_ms(self, feeds: dict[str, np.ndarray]) -> tuple[float, float]:
        """Wall and thread CPU time of one forward pass on the given inputs, ms."""
        torch = self._torch
        tensors = {k: torch.from_numpy(v) for k, v in feeds.items()}
        c0, t0 = time.thread_time(), time.perf_counter()
        with torch.inference_mode():
            self.model(**tensors)
        return (time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3


def _onnx_cpu_ms(predictor: Predictor, inputs: GraphInputs) -> float:
    """Thread CPU time of one onnxruntime run (intra-op threads 1: it runs on this thread), ms."""
    c0 = time.thread_time()
    predictor.predict(inputs)
    return (time.thread_time() - c0) * 1e3


def interleaved_frames(
    predictors: Sequence[Predictor], targets: int, objects: int, frames: int, seed: int, desc: str, show_progress: bool
) -> Iterator[list[tuple[VehicleState, float]]]:
    """Run ``frames`` timed frames of one case through fresh per-scene states, one per predictor.

    Each serialised frame goes through every predictor's own state in turn, the order rotated every
    frame, so that on a machine whose speed drifts all predictors' frames are timed in the same moments.

    Yields:
        After each timed frame, per predictor (in the given order): its state (``last_timing``,
        ``last_window_ms``, ``last_inputs``) and the thread CPU time of its ``update_bytes``, ms.

    Raises:
        GraphsimInputError: A timed frame did not predict all ``targets`` pedestrians.
    """
    lane_map = grid_lane_map()
    window = max(p.metadata.preprocess.window_frames for p in predictors)
    done = 0
    scene = 0
    with tqdm(total=frames, desc=desc, disable=not show_progress) as bar:
        while done < frames:
            states = [VehicleState(p, lane_map) for p in predictors]
            msgs = [m.SerializeToString() for m in synthetic_scene(targets, objects, SCENE_FRAMES, seed=seed + scene)]
            for i, data in enumerate(msgs):
                if done >= frames:
                    break
                c_ms = [0.0] * len(states)
                for k in np.roll(np.arange(len(states)), -(i % len(states))).tolist():
                    c0 = time.thread_time()
                    states[k].update_bytes(data)
                    c_ms[k] = (time.thread_time() - c0) * 1e3
                if i < window - 1:
                    continue
                for predictor, state in zip(predictors, states, strict=True):
                    inputs = state.last_inputs
                    if inputs is None or inputs.num_targets != targets:
                        raise GraphsimInputError(
                            f"case ({targets}, {objects}), {predictor.model_path}: frame {i} predicted "
                            f"{0 if inputs is None else inputs.num_targets} targets, expected {targets}"
                        )
                yield list(zip(states, c_ms, strict=True))
                done += 1
                bar.update(1)
            scene += 1


def _timed_frames(
    predictor: Predictor, targets: int, objects: int, frames: int, seed: int, desc: str, show_progress: bool
) -> Iterator[tuple[VehicleState, float]]:
    """:func:`interleaved_frames` of one predictor: its state and ``update_bytes`` CPU ms per timed frame."""
    for (timed,) in interleaved_frames([predictor], targets, objects, frames, seed, desc, show_progress):
        yield timed


def bench_case(
    predictor: Predictor,
    targets: int,
    objects: int,
    frames: int,
    torch_model: TorchEager | None,
    seed: int = 0,
    show_progress: bool = True,
) -> dict[str, Any]:
    """Latency of ``frames`` timed frames of one case.

    The runtime is timed in a pass of its own; torch eager then runs in a second pass over the
    same (deterministic) frames: interleaved, its forward passes evicted the runtime's caches
    between timed frames and inflated decode and preprocess (``graphsim-stream`` runs no torch).

    Returns:
        ``{"targets", "objects", "frames", "<stage>_ms": {"median", "p99"}, "total_ms": {...},
        "window_ms" and "prepare_ms": {...} (the two parts of "preprocess_ms": resampling the
        history onto the grid + window assembly, and ``Preprocessor.prepare``),
        "total_cpu_ms": {...} (this thread's CPU time per frame: less inflated by other processes
        on a shared machine), "torch": {"inference_ms",
        "inference_cpu_ms", "onnx_inference_cpu_ms", "total_ms", "total_cpu_ms", "speedup_inference",
        "speedup_inference_cpu", "speedup_total", "speedup_total_cpu"} | None}``: speed-ups are
        torch / onnxruntime medians on the same inputs.
    """
    stats = TimingStats()
    cpu_ms: list[float] = []
    window_ms: list[float] = []
    desc = f"runtime P={targets} N={objects}"
    for state, c_ms in _timed_frames(predictor, targets, objects, frames, seed, desc, show_progress):
        stats.add(state.last_timing)
        cpu_ms.append(c_ms)
        window_ms.append(state.last_window_ms)
    result: dict[str, Any] = {"targets": targets, "objects": objects, "frames": len(stats)}
    result.update(stats.summary())
    result["window_ms"] = percentiles(window_ms).to_dict()
    result["prepare_ms"] = percentiles(stats.samples_ms("preprocess") - np.asarray(window_ms)).to_dict()
    result["total_cpu_ms"] = percentiles(cpu_ms).to_dict()
    if torch_model is None:
        result["torch"] = None
        return result
    # Per frame: torch wall, torch CPU, onnxruntime CPU (same inputs), totals with torch (wall, CPU).
    base_ms = stats.samples_ms("total") - stats.samples_ms("inference")
    rows = []
    for k, (state, _) in enumerate(
        _timed_frames(predictor, targets, objects, frames, seed, f"torch P={targets} N={objects}", show_progress)
    ):
        feeds = state.last_inputs.feeds()
        t_ms, t_cpu = torch_model.predict_ms(feeds)
        o_cpu = _onnx_cpu_ms(predictor, state.last_inputs)
        rows.append((t_ms, t_cpu, o_cpu, base_ms[k] + t_ms, cpu_ms[k] - o_cpu + t_cpu))
    t_ms, t_cpu, o_cpu, tot_ms, tot_cpu = (percentiles(col) for col in np.array(rows).T)
    result["torch"] = {
        "inference_ms": t_ms.to_dict(),
        "inference_cpu_ms": t_cpu.to_dict(),
        "onnx_inference_cpu_ms": o_cpu.to_dict(),
        "total_ms": tot_ms.to_dict(),
        "total_cpu_ms": tot_cpu.to_dict(),
        "speedup_inference": t_ms.median / result["inference_ms"]["median"],
        "speedup_inference_cpu": t_cpu.median / o_cpu.median,
        "speedup_total": tot_ms.median / result["total_ms"]["median"],
        "speedup_total_cpu": tot_cpu.median / result["total_cpu_ms"]["median"],
    }
    return result


def bench_annotate_throughput(model_path: str | None, log: Path | None = None) -> dict[str, Any]:
    """``graphsim annotate`` on one log (default the bundled demo log) in this process, one thread."""
    from graphsim.runtime.apps.annotate import annotate_file
    from graphsim.runtime.apps.annotate_options import AnnotateOptions
    from graphsim.tools.demo.demo import bundled_demo_log

    log = log or bundled_demo_log()
    with tempfile.TemporaryDirectory(prefix="graphsim-bench-") as tmp:
        summary = annotate_file(log, Path(tmp) / "annotated.mcap", AnnotateOptions(model_path=model_path))
    return {
        "log": log.name,
        "frames": summary.frames,
        "predictions": summary.predictions,
        "wall_s": summary.wall_s,
        "frames_per_s": summary.frames / summary.wall_s,
        "latency": summary.timing.summary(),
    }


def bench_runtime(
    model_path: str | None = None,
    cases: Sequence[tuple[int, int]] = CASES,
    frames: int = 1000,
    checkpoint: str | None = None,
    torch_ratio: bool = True,
    annotate: bool = True,
    zenoh: bool = True,
    zenoh_duration_s: float = 20.0,
    seed: int = 0,
    show_progress: bool = True,
) -> dict[str, Any]:
    """The full runtime benchmark (see the module docstring).

    Returns:
        ``{"model", "model_id", "threads": 1, "machine": {...} (CPU, ISA flags, versions:
        :func:`~graphsim.tools.bench.machine.machine_info`), "stages", "torch_model", "cases": [...],
        "annotate": {...} | None, "zenoh": {...} | None}``.
    """
    predictor = Predictor(model_path, intra_op_threads=1)
    torch_model = TorchEager(predictor, checkpoint) if torch_ratio else None
    out: dict[str, Any] = {
        "model": str(predictor.model_path),
        "model_id": predictor.model_id,
        "threads": 1,
        "machine": machine_info(),
        "stages": list(STAGES),
        "torch_model": None if torch_model is None else torch_model.source,
        "cases": [
            bench_case(predictor, p, n, frames, torch_model, seed=seed, show_progress=show_progress) for p, n in cases
        ],
    }
    out["annotate"] = bench_annotate_throughput(model_path) if annotate else None
    if zenoh:
        from graphsim.tools.bench.zenoh_bench import bench_zenoh_latency

        out["zenoh"] = bench_zenoh_latency(model_path, rate_hz=10.0, duration_s=zenoh_duration_s)
    else:
        out["zenoh"] = None
    return out
