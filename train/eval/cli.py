"""``graphsim eval``: score a run or an ONNX model, or reproduce the paper's tables (``--tables``)."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from graphsim.runtime.common.configio import load_config
from graphsim.runtime.common.errors import GraphsimInputError, require_extra
from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.train.data.arguments import add_window_arguments
from graphsim.train.data.config import DataConfig, Split
from graphsim.train.data.windows import default_cache_dir


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``graphsim eval``."""
    parser.add_argument("model", type=Path, nargs="?", help="run folder or exported .onnx file")
    parser.add_argument("--data", type=Path, required=True, help="folder of labelled .mcap logs")
    parser.add_argument(
        "--split", default="test", choices=["train", "val", "test", "all"], help="windows to score (default test)"
    )
    parser.add_argument("--out", type=Path, default=None, help="report file (JSON), or the tables folder")
    parser.add_argument("--data-config", type=Path, default=None, help="DataConfig .json/.yaml (default: the run's)")
    parser.add_argument("--batch-size", type=int, default=256, help="windows per forward pass")
    add_window_arguments(parser)
    tables = parser.add_argument_group("paper tables (--tables)")
    tables.add_argument("--tables", action="store_true", help="train and evaluate Tables I-III and the sign comparison")
    tables.add_argument("--which", default="I,II,III,sign", help="comma-separated tables (default I,II,III,sign)")
    tables.add_argument("--config", default="tuned", help="train config for the tables: paper, tuned or a file")
    tables.add_argument("--seeds", type=int, default=3, help="training seeds 0..S-1 (default 3)")
    tables.add_argument("--epochs", type=int, default=None, help="epochs (overrides the config's)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default 1; tables: the config's)")
    tables.add_argument("--preprocess", type=Path, default=None, help="base PreprocessConfig .json/.yaml")


def _data_config(args: argparse.Namespace) -> DataConfig | None:
    config = load_config(DataConfig, args.data_config) if args.data_config else None
    if args.ignore_manifest:
        config = dataclasses.replace(config or DataConfig(), use_manifest=False)
    if args.test_family is not None:
        config = dataclasses.replace(config or DataConfig(), test_family=args.test_family)
    return config


def _run_tables(args: argparse.Namespace, cache: Path | None) -> int:
    require_extra("torch", "train")
    from graphsim.train.eval.tables import run_tables
    from graphsim.train.fit.trainer import resolve_train_config

    if args.model is not None:
        raise GraphsimInputError("--tables trains its own models: give no MODEL")
    if args.seeds < 1:
        raise GraphsimInputError(f"--seeds must be >= 1, got {args.seeds}")
    config = resolve_train_config(args.config)
    changes = {k: v for k, v in (("epochs", args.epochs), ("num_threads", args.threads)) if v is not None}
    config = dataclasses.replace(config, **changes)
    import torch

    torch.set_num_threads(config.num_threads)  # the evaluations between fits too
    out = args.out or Path("tables")
    report = run_tables(
        data_dir=args.data,
        out_dir=out,
        train_config=config,
        seeds=list(range(args.seeds)),
        tables=[t.strip() for t in args.which.split(",") if t.strip()],
        base_preprocess=load_config(PreprocessConfig, args.preprocess) if args.preprocess else None,
        data_config=_data_config(args),
        cache_dir=cache,
        progress=not args.no_progress,
    )
    print((out / "tables.md").read_text())
    print(json.dumps({"out": str(out), "variants": len(report["variants"]), "seeds": report["seeds"]}))
    return 0


def run(args: argparse.Namespace) -> int:
    """Evaluate and print the JSON report; with ``--out``, also write it there with a reliability-diagram
    PNG beside it (never beside the model, which may sit in an installed package)."""
    cache = None if args.no_cache else (args.cache_dir or default_cache_dir())
    if args.tables:
        return _run_tables(args, cache)
    if args.model is None:
        raise GraphsimInputError("give a MODEL (run folder or .onnx file), or --tables")
    if args.batch_size < 1:
        raise GraphsimInputError(f"--batch-size must be >= 1, got {args.batch_size}")
    from graphsim.train.eval.evaluate import evaluate_model, write_report

    if args.model.is_dir():
        require_extra("torch", "train")
        import torch

        torch.set_num_threads(args.threads or 1)

    report, labels, probs = evaluate_model(
        args.model,
        args.data,
        split=None if args.split == "all" else Split(args.split),
        data_config=_data_config(args),
        cache_dir=cache,
        batch_size=args.batch_size,
        progress=not args.no_progress,
        test_family=args.test_family,
    )
    if args.out is not None:
        from graphsim.train.eval.calibration import plot_reliability, reliability

        png = plot_reliability(
            {report["split"]: reliability(labels, probs)},
            args.out.with_suffix(".reliability.png"),
            f"{report['model_id']}",
        )
        report["reliability_png"] = str(png)
        write_report(report, args.out)
        report["report_file"] = str(args.out)
    print(json.dumps(report, indent=1, sort_keys=True))
    return 0
