"""``graphsim prepare``: fill the prepared-window cache that ``graphsim train`` / ``eval`` read.

The same preparation those commands run on a cache miss (:func:`graphsim.train.data.windows.prepare_dataset`,
the same cache key for the same data, preprocessing and split settings), here or with
``--engine ray`` one Ray task per log for reading and for both preparation passes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from graphsim.runtime.common.configio import load_config
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.train.data.config import DataConfig, Split
from graphsim.train.data.windows import cache_path, default_cache_dir, prepare_dataset
from graphsim.train.models.choice import ModelChoice, add_model_argument, preprocess_for


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``graphsim prepare``."""
    parser.add_argument("--data", type=Path, required=True, help="folder of labelled .mcap logs")
    add_model_argument(parser, "the model that will train on the windows, which picks the preprocessing")
    parser.add_argument("--preprocess", type=Path, default=None, help="PreprocessConfig .json/.yaml file")
    parser.add_argument("--data-config", type=Path, default=None, help="DataConfig .json/.yaml file (split, protocol)")
    parser.add_argument(
        "--ignore-manifest", action="store_true", help="split 70/30 by pedestrian even when manifest.json exists"
    )
    parser.add_argument(
        "--split",
        default="all",
        choices=["all", *(s.value for s in Split)],
        help="prepare every split (what train reads) or one (what 'eval --split' reads)",
    )
    parser.add_argument("--cache-dir", type=Path, default=None, help="prepared-window cache (default ~/.cache)")
    parser.add_argument("--engine", choices=["processes", "ray"], default="processes", help="ray: a task per log")
    parser.add_argument("--address", default=None, help="--engine ray: an existing cluster (default: a local Ray)")
    parser.add_argument("--workers", type=int, default=None, help="--engine ray: CPUs of a local Ray (default all)")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")


def run(args: argparse.Namespace) -> int:
    """Prepare (or find) the cache entry and print it as JSON."""
    if args.engine != "ray" and (args.address is not None or args.workers is not None):
        raise GraphsimInputError("--address and --workers need --engine ray")
    preprocess = preprocess_for(
        ModelChoice(args.model),
        load_config(PreprocessConfig, args.preprocess) if args.preprocess else PreprocessConfig(),
    )
    data_config = load_config(DataConfig, args.data_config) if args.data_config else DataConfig()
    if args.ignore_manifest:
        data_config = dataclasses.replace(data_config, use_manifest=False)
    cache = args.cache_dir or default_cache_dir()
    splits = None if args.split == "all" else [Split(args.split)]
    kwargs = {"cache_dir": cache, "progress": not args.no_progress, "splits": splits}
    if args.engine == "ray":
        from graphsim.runtime.apps.fleet import ray_log_map, ray_session

        with ray_session(args.address, args.workers):
            data = prepare_dataset(
                args.data, preprocess, data_config, map_logs=ray_log_map(show_progress=not args.no_progress), **kwargs
            )
    else:
        data = prepare_dataset(args.data, preprocess, data_config, **kwargs)
    report = {"cache": str(cache_path(cache, data.cache_key)), "cache_key": data.cache_key, "stats": data.stats}
    print(json.dumps(report, indent=1))
    return 0
