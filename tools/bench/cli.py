"""``graphsim bench {preprocess,runtime}``: thin wrappers over :mod:`graphsim.tools.bench`."""

from __future__ import annotations

import argparse
import json
from typing import Any

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.tools.bench.preprocess_bench import CASES


def _cases(text: str) -> list[tuple[int, int]]:
    """``"1x10,20x100"`` → [(1, 10), (20, 100)]."""
    try:
        cases = [tuple(int(v) for v in item.split("x")) for item in text.split(",")]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"cases must look like 1x10,20x100: {exc}") from exc
    if any(len(c) != 2 or not 0 < c[0] <= c[1] for c in cases):
        raise argparse.ArgumentTypeError(f"each case is PxN with 0 < P <= N, got {text!r}")
    return cases  # type: ignore[return-value]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register ``graphsim bench``'s benchmarks and options."""
    parser.add_argument("benchmark", choices=("preprocess", "runtime"), help="what to measure")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.add_argument(
        "--cases",
        type=_cases,
        default=list(CASES),
        help="(targets x objects) cases, default " + ",".join(f"{p}x{n}" for p, n in CASES),
    )
    parser.add_argument("--windows", type=int, default=1000, help="windows (preprocess) or frames (runtime) per case")
    parser.add_argument("--seed", type=int, default=0, help="seed of the synthetic scenes")
    parser.add_argument("--plot", default=None, help="write a PNG plot here")
    parser.add_argument(
        "--model",
        default=None,
        help="ONNX file or shipped model (default | default-int8 | paper); preprocess: use its preprocessing config "
        "(default: PreprocessConfig()), as the runtime frame does",
    )
    parser.add_argument(
        "--log",
        action="append",
        default=None,
        help="preprocess: time this recorded mcap log's windows on its own map instead of the synthetic cases "
        "(repeatable; --windows per log)",
    )
    parser.add_argument("--checkpoint", default=None, help="runtime: the model's training run for torch eager")
    parser.add_argument("--no-torch", action="store_true", help="runtime: skip the torch eager comparison")
    parser.add_argument("--no-annotate", action="store_true", help="runtime: skip the annotate throughput")
    parser.add_argument("--no-zenoh", action="store_true", help="runtime: skip the zenoh end-to-end latency")
    parser.add_argument("--zenoh-duration-s", type=float, default=20.0, help="runtime: seconds of 10 Hz zenoh traffic")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def _single_thread() -> Any:
    """Limit BLAS / OpenMP pools to one thread when threadpoolctl is installed (it comes with scikit-learn)."""
    import contextlib
    import importlib.util

    if importlib.util.find_spec("threadpoolctl") is None:
        return contextlib.nullcontext()
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1)


def _print_table(result: dict[str, Any], benchmark: str) -> None:
    for case in result["cases"]:
        head = f"P={case['targets']:>3} N={case['objects']:>4}"
        if "log" in case:
            head = (
                f"{case['log']} ({case['lanes']} lanes, {case['drivable_polygons']} polygons): "
                f"P={case['targets']:.1f} N={case['objects']:.1f}"
            )
        if benchmark == "preprocess":
            pm = case["preprocess_ms"]
            print(f"{head}  preprocess {pm['median']:.3f} ms median, {pm['p99']:.3f} ms p99")
        else:
            stages = "  ".join(
                f"{s} {case[f'{s}_ms']['median']:.3f}" for s in ("decode", "preprocess", "inference", "encode")
            )
            line = f"{head}  total {case['total_ms']['median']:.3f} / {case['total_ms']['p99']:.3f} ms  ({stages})"
            if case.get("torch"):
                t = case["torch"]
                line += (
                    f"  torch/onnx x{t['speedup_total']:.2f} total (CPU x{t['speedup_total_cpu']:.2f}), "
                    f"x{t['speedup_inference']:.2f} inference (CPU x{t['speedup_inference_cpu']:.2f})"
                )
            line += f"  CPU total {case['total_cpu_ms']['median']:.3f} / {case['total_cpu_ms']['p99']:.3f} ms"
            print(line)
    if benchmark == "runtime":
        if result.get("annotate"):
            print(f"annotate: {result['annotate']['frames_per_s']:.1f} frames/s on {result['annotate']['log']}")
        if result.get("zenoh"):
            z = result["zenoh"]
            print(
                f"zenoh end to end: {z['latency_ms']['median']:.3f} ms median, {z['latency_ms']['p99']:.3f} ms p99 "
                f"({z['frames_answered']}/{z['frames_sent']} frames answered)"
            )


def run(args: argparse.Namespace) -> int:
    """Run one benchmark; exit 1 if the zenoh run lost frames or the stream did not exit cleanly."""
    if args.windows < 1:
        raise GraphsimInputError(f"--windows must be >= 1, got {args.windows}")
    if args.log and args.benchmark != "preprocess":
        raise GraphsimInputError("--log applies to 'graphsim bench preprocess' only")
    with _single_thread():
        if args.benchmark == "preprocess":
            from graphsim.tools.bench.preprocess_bench import bench_preprocess

            config, source = None, "PreprocessConfig()"
            if args.model is not None:
                from graphsim.runtime.inference.predictor import Predictor

                predictor = Predictor(args.model)
                config, source = predictor.metadata.preprocess, str(predictor.model_path)
            if args.log:
                from graphsim.tools.bench.preprocess_bench import bench_preprocess_logs

                result = bench_preprocess_logs(
                    args.log, args.windows, config, show_progress=not args.no_progress, config_source=source
                )
            else:
                result = bench_preprocess(
                    args.cases, args.windows, args.seed, config, not args.no_progress, config_source=source
                )
        else:
            from graphsim.tools.bench.runtime_bench import bench_runtime

            result = bench_runtime(
                args.model,
                args.cases,
                args.windows,
                checkpoint=args.checkpoint,
                torch_ratio=not args.no_torch,
                annotate=not args.no_annotate,
                zenoh=not args.no_zenoh,
                zenoh_duration_s=args.zenoh_duration_s,
                seed=args.seed,
                show_progress=not args.no_progress,
            )
    if args.plot:
        from graphsim.tools.bench.plots import plot_preprocess, plot_runtime

        (plot_preprocess if args.benchmark == "preprocess" else plot_runtime)(result, args.plot)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        _print_table(result, args.benchmark)
    zenoh = result.get("zenoh")
    failed = zenoh is not None and (zenoh["frames_answered"] != zenoh["frames_sent"] or zenoh["stream_exit_code"] != 0)
    return 1 if failed else 0
