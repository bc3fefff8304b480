"""Generalisation benchmark: trained runs scored in-distribution, in a rotated world and on
held-out data, at the threshold their rule chooses on the validation split.

``python -m graphsim.train.eval.generalisation --data DIR --runs RUN [RUN ...] [--rotate-deg 45]
[--ood NAME=DIR[:SPLIT]] --out OUT.json``

Per run: the threshold is chosen on DIR's validation split (``ThresholdRule.VAL_MAX_F1``, never the
test split); DIR's test split gives ROC-AUC, average precision, ECE, the paper's thresholded AUC,
F1 / precision / recall at that threshold; the same test logs with the whole world (tracks, ego,
map) rotated by each ``--rotate-deg`` give ROC-AUC and the largest per-window probability change;
each ``--ood`` data set (split ``all`` unless named) is scored at the same threshold. Prints JSON
(and writes it to ``--out``) and a markdown table of mean ± sample std per run group (the run
folder's name without its ``-sN`` seed suffix).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.train.data.config import DataConfig, Split
from graphsim.train.data.windows import default_cache_dir
from graphsim.train.eval.evaluate import evaluate_model, load_scorer
from graphsim.train.eval.metrics import binary_metrics
from graphsim.train.eval.threshold import ThresholdRule, choose_threshold

_COLUMNS = (
    ("test", "roc_auc"),
    ("test", "average_precision"),
    ("test", "ece"),
    ("test", "f1"),
    ("test", "precision"),
    ("test", "recall"),
)


def _scores(model: Path, data: Path, split: Split | None, cache: Path | None, rotate_deg: float = 0.0) -> tuple:
    base = load_scorer(model).data_config or DataConfig()
    dc = dataclasses.replace(base, world_rotation_deg=rotate_deg)
    _, labels, probs = evaluate_model(model, data, split, dc, cache, progress=False)
    return labels, probs


def bench_run(
    run: Path, data: Path, rotate_deg: list[float], ood: dict[str, tuple[Path, Split | None]], cache: Path | None
) -> dict[str, Any]:
    """Every score of one run (see the module docstring)."""
    val_y, val_p = _scores(run, data, Split.VAL, cache)
    threshold = choose_threshold(ThresholdRule.VAL_MAX_F1, 0.5, val_y, val_p)
    out: dict[str, Any] = {"run": str(run), "threshold": threshold, "threshold_rule": ThresholdRule.VAL_MAX_F1.value}
    test_y, test_p = _scores(run, data, Split.TEST, cache)
    out["val"] = binary_metrics(val_y, val_p, threshold).to_json_dict()
    out["test"] = binary_metrics(test_y, test_p, threshold).to_json_dict()
    for deg in rotate_deg:
        y, p = _scores(run, data, Split.TEST, cache, deg)
        if not np.array_equal(y, test_y):
            raise GraphsimInputError(f"{run}: the rotated world gave other windows than the original")
        m = binary_metrics(y, p, threshold).to_json_dict()
        m["max_abs_dprob"] = float(np.abs(p - test_p).max())
        m["mean_abs_dprob"] = float(np.abs(p - test_p).mean())
        out[f"rot{deg:g}"] = m
    for name, (path, split) in ood.items():
        y, p = _scores(run, path, split, cache)
        out[name] = binary_metrics(y, p, threshold).to_json_dict()
    return out


def _group(run: str) -> str:
    return re.sub(r"-s\d+$", "", Path(run).name)


def markdown(results: list[dict[str, Any]]) -> str:
    """Mean ± sample std per run group of the headline scores."""
    extra = [k for k in results[0] if k not in ("run", "threshold", "threshold_rule", "val", "test")]
    cols = [*_COLUMNS]
    for k in extra:
        cols.append((k, "roc_auc"))
        cols.append((k, "max_abs_dprob") if k.startswith("rot") else (k, "recall"))
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        groups.setdefault(_group(r["run"]), []).append(r)
    head = "| runs | seeds | threshold | " + " | ".join(f"{s} {m}" for s, m in cols) + " |"
    lines = [head, "|" + "---|" * (len(cols) + 3)]
    for name, rs in groups.items():
        cells = [name, str(len(rs)), _cell([r["threshold"] for r in rs])]
        for s, m in cols:
            cells.append(_cell([r[s][m] for r in rs if s in r and r[s].get(m) is not None]))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _cell(values: list[float]) -> str:
    if not values:
        return "—"
    mean = float(np.mean(values))
    return f"{mean:.3f} ± {float(np.std(values, ddof=1)):.3f}" if len(values) > 1 else f"{mean:.3f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True, help="the training benchmark (val and test splits)")
    parser.add_argument("--runs", type=Path, nargs="+", required=True, help="run folders")
    parser.add_argument("--rotate-deg", type=float, nargs="*", default=[45.0], help="world rotations of the test logs")
    parser.add_argument("--ood", action="append", default=[], help="NAME=DIR[:SPLIT] held-out data (split all)")
    parser.add_argument("--cache-dir", type=Path, default=None)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None, help="JSON file")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    ood: dict[str, tuple[Path, Split | None]] = {}
    for spec in args.ood:
        name, _, rest = spec.partition("=")
        path, _, split = rest.partition(":")
        ood[name] = (Path(path), Split(split) if split and split != "all" else None)
    cache = args.cache_dir or default_cache_dir()
    results = []
    try:
        for run in args.runs:
            results.append(bench_run(run, args.data, args.rotate_deg, ood, cache))
            if args.out:
                args.out.write_text(json.dumps(results, indent=1))
    except GraphsimInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(results, indent=1))
    print(markdown(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
