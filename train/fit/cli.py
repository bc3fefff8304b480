"""``graphsim train``: train Graph-SIM or a baseline on labelled logs into a run folder."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from graphsim.runtime.common.configio import load_config
from graphsim.runtime.common.errors import require_extra
from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.train.data.arguments import add_window_arguments
from graphsim.train.data.config import DataConfig
from graphsim.train.data.windows import default_cache_dir
from graphsim.train.models.choice import ModelChoice, add_model_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``graphsim train``."""
    parser.add_argument("--data", type=Path, required=True, help="folder of labelled .mcap logs")
    parser.add_argument("--out", type=Path, required=True, help="run folder to write")
    parser.add_argument("--config", default="paper", help="train config: paper, tuned or a .json/.yaml file")
    add_model_argument(parser, "model to train")
    parser.add_argument("--seed", type=int, default=None, help="training seed (overrides the config's)")
    parser.add_argument("--epochs", type=int, default=None, help="epochs (overrides the config's)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (overrides the config's)")
    parser.add_argument("--preprocess", type=Path, default=None, help="PreprocessConfig .json/.yaml file")
    parser.add_argument("--data-config", type=Path, default=None, help="DataConfig .json/.yaml file (split, protocol)")
    parser.add_argument("--model-config", type=Path, default=None, help="ModelConfig field overrides, .json/.yaml")
    parser.add_argument("--model-id", default=None, help="identifier stored in the checkpoint")
    add_window_arguments(parser)


def _overrides_file(path: Path | None) -> dict:
    """ModelConfig fields set in ``path`` (validated: unknown keys and bad values are errors)."""
    if path is None:
        return {}
    from graphsim.train.models.config import ModelConfig

    cfg = load_config(ModelConfig, path)
    import yaml  # JSON is YAML: one reader gives the keys the file sets

    return {k: getattr(cfg, k) for k in yaml.safe_load(path.read_text()) or {}}


def run(args: argparse.Namespace) -> int:
    """Train and print the run summary as JSON."""
    require_extra("torch", "train")
    from graphsim.train.fit.runs import train_run
    from graphsim.train.fit.trainer import resolve_train_config

    train_config = resolve_train_config(args.config)
    changes = {
        k: v for k, v in (("seed", args.seed), ("epochs", args.epochs), ("num_threads", args.threads)) if v is not None
    }
    train_config = dataclasses.replace(train_config, **changes)
    import torch

    torch.set_num_threads(train_config.num_threads)  # evaluation after training too: oversubscription is slow
    preprocess = load_config(PreprocessConfig, args.preprocess) if args.preprocess else PreprocessConfig()
    data_config = load_config(DataConfig, args.data_config) if args.data_config else DataConfig()
    if args.ignore_manifest:
        data_config = dataclasses.replace(data_config, use_manifest=False)
    if args.test_family is not None:
        data_config = dataclasses.replace(data_config, test_family=args.test_family)
    cache = None if args.no_cache else (args.cache_dir or default_cache_dir())
    summary = train_run(
        data_dir=args.data,
        run_dir=args.out,
        choice=ModelChoice(args.model),
        train_config=train_config,
        preprocess=preprocess,
        data_config=data_config,
        model_overrides=_overrides_file(args.model_config),
        cache_dir=cache,
        model_id=args.model_id,
        progress=not args.no_progress,
    )
    print(json.dumps(summary.to_json_dict(), indent=1))
    return 0
