"""Inference latency of an exported model: onnxruntime vs torch eager, side by side.

``python -m graphsim.tools.bench.torch_compare [--run RUN | --preset paper|compact | --compare A.onnx B.onnx ...]
[--nodes 24]``
prints JSON: the ONNX file size and, for batch sizes 1 / 16 / 64 (targets per call), median and
p99 wall latency and median CPU time (``process_time``, robust on a loaded machine) of both
backends on the same inputs. Without ``--run`` a :data:`MODEL_PRESETS` architecture (default
"paper") with untrained weights is measured (latency does not depend on the weight values).
``--compare`` times exported models against each other, interleaved (before / after an export change),
with ``--torch-run RUN`` the run's torch eager model too.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch
from torch import nn
from tqdm import tqdm

from graphsim.export.onnx_export import example_inputs, export_onnx
from graphsim.runtime.common.configio import to_dict
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.runtime.preprocessing.inputs import INPUT_NAMES, OUTPUT_NAME, ModelMetadata
from graphsim.train.fit.checkpoint import load_checkpoint
from graphsim.train.models.config import MODEL_PRESETS
from graphsim.train.models.registry import build_model

BATCH_SIZES = (1, 16, 64)


def _latencies_ms(call: Callable[[], object], repeats: int, warmup: int = 5) -> np.ndarray:
    """(repeats, 2) wall and CPU (process_time) milliseconds per call."""
    for _ in range(warmup):
        call()
    out = np.empty((repeats, 2))
    for i in range(repeats):
        wall, cpu = time.perf_counter_ns(), time.process_time_ns()
        call()
        out[i] = (time.perf_counter_ns() - wall) / 1e6, (time.process_time_ns() - cpu) / 1e6
    return out


def _summary(latencies_ms: np.ndarray, batch: int) -> dict[str, float]:
    median = float(np.median(latencies_ms[:, 0]))
    return {
        "median_ms": round(median, 4),
        "p99_ms": round(float(np.percentile(latencies_ms[:, 0], 99)), 4),
        "cpu_median_ms": round(float(np.median(latencies_ms[:, 1])), 4),
        "windows_per_s": round(batch / median * 1e3, 1),
    }


def _cpu_session(path: str | Path, threads: int) -> ort.InferenceSession:
    """An onnxruntime CPU session with ``threads`` intra-op threads and one inter-op thread."""
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def _feeds(tensors: tuple[torch.Tensor, ...]) -> dict[str, np.ndarray]:
    """The ONNX feeds of example input tensors (in ``INPUT_NAMES`` order)."""
    return {name: t.numpy() for name, t in zip(INPUT_NAMES, tensors, strict=True)}


def bench_inference(
    model: nn.Module,
    metadata: ModelMetadata,
    onnx_path: str | Path,
    batch_sizes: Sequence[int] = BATCH_SIZES,
    nodes: int = 24,
    threads: int = 1,
    repeats: int = 100,
) -> dict:
    """Median / p99 latency of torch eager and onnxruntime on identical random inputs.

    Args:
        model: The torch model (eval mode).
        metadata: Its metadata (input sizes).
        onnx_path: Its ONNX export.
        batch_sizes: Targets per call.
        nodes: N, nodes per target graph (padded size).
        threads: Intra-op threads for both backends.
        repeats: Timed calls per backend and batch size (after 5 warm-up calls).

    Returns:
        JSON-ready dict: file size, settings, and per batch size ``{"torch": {...}, "onnxruntime": {...}}``
        with ``median_ms``, ``p99_ms``, ``cpu_median_ms`` and ``windows_per_s``; plus the max |Δp| between backends.
    """
    torch.set_num_threads(threads)
    session = _cpu_session(onnx_path, threads)
    model = model.eval()
    results: dict[str, dict] = {}
    max_diff = 0.0
    for batch in tqdm(batch_sizes, desc="batch sizes"):
        tensors = example_inputs(metadata, targets=batch, nodes=nodes, seed=batch)
        feeds = _feeds(tensors)

        def run_torch(tensors: tuple[torch.Tensor, ...] = tensors) -> np.ndarray:
            with torch.inference_mode():
                return model(*tensors).numpy()

        def run_ort(feeds: dict[str, np.ndarray] = feeds) -> np.ndarray:
            return session.run([OUTPUT_NAME], feeds)[0]

        max_diff = max(max_diff, float(np.max(np.abs(run_torch() - run_ort()))))
        results[str(batch)] = {
            "torch": _summary(_latencies_ms(run_torch, repeats), batch),
            "onnxruntime": _summary(_latencies_ms(run_ort, repeats), batch),
        }
    return {
        "onnx_file_bytes": Path(onnx_path).stat().st_size,
        "nodes": nodes,
        "threads": threads,
        "repeats": repeats,
        "torch_version": torch.__version__,
        "onnxruntime_version": ort.__version__,
        "model_config": metadata.model_config,
        "max_abs_diff": max_diff,
        "latency": results,
    }


def compare_onnx_cpu(
    onnx_paths: Sequence[str | Path],
    metadata: ModelMetadata,
    targets: int = 20,
    nodes: int = 24,
    threads: int = 1,
    repeats: int = 100,
    torch_model: nn.Module | None = None,
) -> dict:
    """onnxruntime CPU time of several models on identical inputs, interleaved call by call.

    Interleaving spreads the machine's load changes evenly over the models, so before / after
    exports compare fairly on a shared machine. With ``torch_model`` its torch eager forward
    (``inference_mode``, ``threads`` torch threads) is timed in the same interleaving.

    Args:
        onnx_paths: Models with the inputs of ``metadata``.
        metadata: Input sizes (T, Q).
        targets: P, targets per call.
        nodes: N, nodes per target graph.
        threads: Intra-op threads.
        repeats: Timed calls per model (after 5 warm-up calls each).
        torch_model: The torch model (eval mode) to time beside them, or ``None``.

    Returns:
        JSON-ready dict: settings and, per path, ``median_ms``, ``p99_ms`` and ``cpu_median_ms``
        (and ``"torch_eager"`` the same for ``torch_model``; each model's median speed-up over it
        as ``speedup_over_torch``).

    Raises:
        GraphsimInputError: A path is given twice (the report is keyed by path).
    """
    if len({str(p) for p in onnx_paths}) != len(onnx_paths):
        raise GraphsimInputError(f"compare: duplicate model paths in {[str(p) for p in onnx_paths]}")
    sessions = [_cpu_session(p, threads) for p in onnx_paths]
    tensors = example_inputs(metadata, targets=targets, nodes=nodes, seed=targets)
    feeds = _feeds(tensors)
    calls: list[Callable[[], object]] = [lambda s=s: s.run([OUTPUT_NAME], feeds) for s in sessions]
    if torch_model is not None:
        torch.set_num_threads(threads)
        torch_model = torch_model.eval()

        def run_torch() -> np.ndarray:
            with torch.inference_mode():
                return torch_model(*tensors).numpy()

        calls.append(run_torch)
    for call in calls:
        _latencies_ms(call, repeats=0)
    times = np.empty((len(calls), repeats, 2))
    for i in tqdm(range(repeats), desc="interleaved calls"):
        for k, call in enumerate(calls):
            times[k, i] = _latencies_ms(call, repeats=1, warmup=0)[0]
    report = {
        "targets": targets,
        "nodes": nodes,
        "threads": threads,
        "repeats": repeats,
        "models": {str(p): _summary(times[k], targets) for k, p in enumerate(onnx_paths)},
    }
    if torch_model is not None:
        report["torch_eager"] = _summary(times[-1], targets)
        torch_cpu = report["torch_eager"]["cpu_median_ms"]
        for row in report["models"].values():
            row["speedup_over_torch"] = round(torch_cpu / row["cpu_median_ms"], 2)
    return report


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: print :func:`bench_inference`'s JSON."""
    parser = argparse.ArgumentParser(prog="python -m graphsim.tools.bench.torch_compare", description=__doc__)
    parser.add_argument("--run", help="training run folder or checkpoint (default: an untrained --preset model)")
    parser.add_argument("--preset", choices=sorted(MODEL_PRESETS), default="paper", help="architecture without --run")
    parser.add_argument("--nodes", type=int, default=24, help="nodes per target graph N (default 24)")
    parser.add_argument("--threads", type=int, default=1, help="intra-op threads for both backends (default 1)")
    parser.add_argument("--repeats", type=int, default=100, help="timed calls per backend and batch size")
    parser.add_argument("--compare", nargs="+", metavar="ONNX", help="time these exported models interleaved instead")
    parser.add_argument("--targets", type=int, default=20, help="targets per call with --compare (default 20)")
    parser.add_argument("--torch-run", help="with --compare: also time this run's torch eager model, interleaved")
    args = parser.parse_args(argv)
    if args.compare:
        import onnx

        props = {p.key: p.value for p in onnx.load(args.compare[0], load_external_data=False).metadata_props}
        metadata = ModelMetadata.from_props(props, args.compare[0])
        torch_model = load_checkpoint(args.torch_run)[0] if args.torch_run else None
        report = compare_onnx_cpu(
            args.compare, metadata, args.targets, args.nodes, args.threads, args.repeats, torch_model
        )
        print(json.dumps(report, indent=2))
        return 0
    if args.run:
        model, metadata = load_checkpoint(args.run)
    else:
        torch.manual_seed(0)
        config = MODEL_PRESETS[args.preset]
        model = build_model(config, PreprocessConfig()).eval()
        metadata = ModelMetadata(
            model_id=f"untrained-{args.preset}", preprocess=PreprocessConfig(), model_config=to_dict(config)
        )
    with tempfile.TemporaryDirectory() as tmp:
        path = export_onnx(model, metadata, Path(tmp) / "model.onnx")
        report = bench_inference(model, metadata, path, nodes=args.nodes, threads=args.threads, repeats=args.repeats)
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
