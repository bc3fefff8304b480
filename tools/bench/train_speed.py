"""Training-throughput benchmark: one ``graphsim train`` run, timed, printed as JSON.

``python -m graphsim.tools.bench.train_speed --data DIR --out RUN [--config paper] [--threads 1]
[--batch-order shuffle|bucketed] [--cache-dir DIR] [--progress]`` trains and reports the
data-preparation wall time (cache miss unless ``--cache-dir`` already holds the windows), the
optimisation wall time, windows per second over all epochs, the end-to-end wall time, and the
machine's load so shared-CPU numbers can be read in context.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from graphsim.runtime.common.configio import to_dict
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.train.data.config import DataConfig
from graphsim.train.models.choice import ModelChoice, add_model_argument


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; exit code 2 on bad input."""
    parser = argparse.ArgumentParser(prog="python -m graphsim.tools.bench.train_speed", description=__doc__)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True, help="run folder to write")
    parser.add_argument("--config", default="paper")
    add_model_argument(parser, "model to train")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--epochs", type=int, default=None)
    parser.add_argument(
        "--batch-order", choices=["shuffle", "bucketed"], default=None, help="override the config's batch_order"
    )
    parser.add_argument("--cache-dir", type=Path, default=None)
    parser.add_argument("--ignore-manifest", action="store_true")
    parser.add_argument("--progress", action="store_true", help="show the progress bars on stderr")
    args = parser.parse_args(argv)

    from graphsim.train.fit.runs import train_run
    from graphsim.train.fit.trainer import BatchOrder, resolve_train_config

    try:
        config = dataclasses.replace(resolve_train_config(args.config), num_threads=args.threads)
        if args.epochs is not None:
            config = dataclasses.replace(config, epochs=args.epochs)
        if args.batch_order is not None:
            config = dataclasses.replace(config, batch_order=BatchOrder(args.batch_order))
        load_before = os.getloadavg()
        start = time.perf_counter()
        summary = train_run(
            args.data,
            args.out,
            ModelChoice(args.model),
            config,
            data_config=DataConfig(use_manifest=not args.ignore_manifest),
            cache_dir=args.cache_dir,
            progress=args.progress,
        )
        wall_s = time.perf_counter() - start
    except GraphsimInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    report = {
        "benchmark": "train_throughput",
        "data": str(args.data),
        "config": args.config,
        "model": args.model,
        "train_config": to_dict(config),
        "torch_threads": args.threads,
        "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "loadavg_1m_before": load_before[0],
        "loadavg_1m_after": os.getloadavg()[0],
        "train_windows": summary.stats.get("train_windows"),
        "epochs": summary.epochs,
        "prepare_wall_s": round(summary.prepare_wall_s, 2),
        "train_wall_s": round(summary.train_wall_s, 2),
        "windows_per_s": round(summary.windows_per_s, 1),
        "total_wall_s": round(wall_s, 2),
        "metrics": {k: v.to_json_dict() for k, v in summary.metrics.items()},
    }
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
