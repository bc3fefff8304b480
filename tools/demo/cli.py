"""``graphsim demo``: a thin wrapper over :func:`graphsim.tools.demo.demo.run_demo`."""

from __future__ import annotations

import argparse
from pathlib import Path

from graphsim.runtime.apps.annotate_options import format_summary
from graphsim.tools.demo.demo import run_demo


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``graphsim demo``."""
    parser.add_argument(
        "--out", type=Path, default=Path("graphsim-demo"), help="output directory (default ./graphsim-demo)"
    )
    parser.add_argument("--model", default=None, help="ONNX file or shipped model (default | default-int8)")
    source = parser.add_mutually_exclusive_group()
    source.add_argument(
        "--sim", dest="use_sim", action="store_const", const=True, help="simulate (needs graphsim[sim])"
    )
    source.add_argument("--bundled", dest="use_sim", action="store_const", const=False, help="use the bundled log")
    parser.add_argument("--seed", type=int, default=0, help="simulation seed")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    """Run the demo and say where its Foxglove-viewable output is."""
    result = run_demo(
        args.out,
        model_path=args.model,
        use_sim=args.use_sim,
        seed=args.seed,
        duration_s=args.duration,
        show_progress=not args.no_progress,
    )
    if result.note:
        print(f"graphsim demo: {result.note}")
    print(f"scene: {result.source} log {result.input_log}")
    print(format_summary(result.summary, []))
    print(
        f"\nOpen {result.output_log.resolve()} in Foxglove (https://app.foxglove.dev, or the desktop app:\n"
        "File > Open local file), add a 3D panel and enable /graphsim/scene and /graphsim/scene_map:\n"
        "pedestrians are boxes from green (not crossing) to red (crossing) over the lane map;\n"
        "/graphsim/crossing holds the raw predictions."
    )
    return 0
