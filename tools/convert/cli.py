"""``graphsim convert nuscenes SRC --out DIR`` and ``graphsim convert av2 SRC --out DIR``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from graphsim.runtime.common.configio import load_config
from graphsim.runtime.preprocessing.protocol import ProtocolConfig
from graphsim.tools.convert.av2 import Av2Config
from graphsim.tools.convert.categories import ClutterPolicy
from graphsim.tools.convert.nuscenes import NuScenesConfig
from graphsim.tools.convert.pipeline import DEFAULT_SPLIT, ConvertOutput, convert_av2, convert_nuscenes
from graphsim.tools.dataset.labeling import LabelConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the ``nuscenes`` and ``av2`` sub-commands."""
    sub = parser.add_subparsers(dest="dataset", required=True, metavar="{nuscenes,av2}")
    for name, help_ in (
        ("nuscenes", "nuScenes v1.0 tables + map expansion 1.3 -> 10 Hz labelled logs"),
        ("av2", "Argoverse 2 sensor log folder(s) -> labelled logs"),
    ):
        p = sub.add_parser(name, help=help_, description=help_)
        p.add_argument("src", type=Path, help="dataset root (nuScenes dataroot; AV2 log folder or folder of logs)")
        p.add_argument("--out", type=Path, required=True, help="output folder for the .mcap logs and manifest.json")
        p.add_argument(
            "--clutter",
            choices=[c.value for c in ClutterPolicy],
            default=ClutterPolicy.OTHER.value,
            help="static clutter (cones, bollards, signs): keep as OTHER or drop (default: other)",
        )
        p.add_argument("--label-config", type=Path, help="JSON/YAML file of LabelConfig fields")
        p.add_argument(
            "--split",
            type=float,
            nargs=3,
            default=list(DEFAULT_SPLIT),
            metavar=("TRAIN", "VAL", "TEST"),
            help="shares of whole logs in the manifest's train/val/test splits (default: 0.7 0.15 0.15)",
        )
        p.add_argument("--no-progress", action="store_true", help="no progress bar")
        p.add_argument("--overwrite", action="store_true", help="replace the logs and manifest already in --out")
        if name == "nuscenes":
            p.add_argument("--version", help="table folder under SRC, e.g. v1.0-mini (default: the only v1.0-*)")
            p.add_argument("--scene", action="append", dest="scenes", help="convert only this scene (repeatable)")
            p.add_argument("--labels", type=Path, help="PePScenes-style label file (.csv or .json)")
            p.add_argument(
                "--max-gap-samples",
                type=int,
                default=NuScenesConfig().max_gap_samples,
                help="bridge annotation gaps of up to this many keyframes by interpolation (default: 1)",
            )


def run(args: argparse.Namespace) -> int:
    """Run the conversion and print the manifest totals as JSON."""
    label_config = load_config(LabelConfig, args.label_config) if args.label_config else LabelConfig()
    clutter = ClutterPolicy(args.clutter)
    split = (args.split[0], args.split[1], args.split[2])
    nuscenes = args.dataset == "nuscenes"
    # the source config is checked before the split fractions (the order of errors a user sees)
    source_config = (
        NuScenesConfig(clutter=clutter, max_gap_samples=args.max_gap_samples)
        if nuscenes
        else Av2Config(clutter=clutter)
    )
    output = ConvertOutput(args.out, label_config, ProtocolConfig(), split, not args.no_progress, args.overwrite)
    if nuscenes:
        manifest = convert_nuscenes(
            args.src, source_config, output, version=args.version, scene_names=args.scenes, label_file=args.labels
        )
    else:
        manifest = convert_av2(args.src, source_config, output)
    for note in manifest["notes"]:
        print(f"graphsim convert: note: {note}", file=sys.stderr)
    print(json.dumps(manifest["totals"]))
    return 0
