"""Generalisation benchmark: trained runs scored in-distribution, in a rotated world and on
held-out data, per calibration and threshold rule, both fitted on the validation split.

``python -m graphsim.train.eval.generalisation --data DIR --runs RUN [RUN ...] [--rotate-deg 45]
[--ood NAME=DIR[:SPLIT]] [--calibrations none logistic] [--rules val_max_f1 val_min_precision_recall]
[--plot RELIABILITY.png] --out OUT.json``

Per torch run, the network's raw logits (before the run's own calibration, if any) are computed
once per data set. Per ``--calibrations`` method the calibration is fitted on DIR's validation
split (``graphsim.train.fit.calibration``, what ``graphsim train`` does), and per ``--rules`` rule the
threshold is chosen on the calibrated validation probabilities (never the test split); DIR's test
split gives ROC-AUC, average precision, ECE, NLL, the paper's thresholded AUC, F1 / precision /
recall at that threshold; the same test logs with the whole world (tracks, ego, map) rotated by
each ``--rotate-deg`` give ROC-AUC and the largest per-window probability change; each ``--ood``
data set (split ``all`` unless named) is scored at the same threshold; the validation entry adds
the calibration's two-fold cross-validated NLL (``cv_nll``). One result per (run,
calibration, rule). Prints JSON (and writes it to ``--out``) and a markdown table of mean ± sample
std per group (the run folder's name without its ``-sN`` seed suffix, calibration, rule);
``--plot`` writes the reliability diagram of every calibration on the ``--plot-sets`` (``test`` and
``--ood`` names), all runs' windows pooled.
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
from graphsim.train.eval.calibration import plot_reliability, reliability
from graphsim.train.eval.evaluate import load_scorer, raw_logits
from graphsim.train.eval.metrics import binary_metrics
from graphsim.train.eval.threshold import ThresholdRule, choose_threshold
from graphsim.train.fit.calibration import Calibration, fit_calibration, mean_nll

_COLUMNS = (
    ("val", "roc_auc"),
    ("val", "cv_nll"),
    ("val", "precision"),
    ("val", "recall"),
    ("test", "roc_auc"),
    ("test", "average_precision"),
    ("test", "ece"),
    ("test", "nll"),
    ("test", "f1"),
    ("test", "precision"),
    ("test", "recall"),
)
_RESERVED = ("run", "calibration", "threshold", "threshold_rule", "val", "test")

Scores = dict[str, tuple[np.ndarray, np.ndarray]]  # data set name -> (labels, raw logits)


def _logits(run: Path, data: Path, split: Split | None, cache: Path | None, rotate_deg: float = 0.0) -> tuple:
    base = load_scorer(run).data_config or DataConfig()
    return raw_logits(run, data, split, dataclasses.replace(base, world_rotation_deg=rotate_deg), cache)


def run_scores(
    run: Path, data: Path, rotate_deg: list[float], ood: dict[str, tuple[Path, Split | None]], cache: Path | None
) -> Scores:
    """(labels, raw logits) of ``run`` on ``val``, ``test``, ``rot<deg>`` and every ``ood`` name."""
    out: Scores = {"val": _logits(run, data, Split.VAL, cache), "test": _logits(run, data, Split.TEST, cache)}
    for deg in rotate_deg:
        y, z = _logits(run, data, Split.TEST, cache, deg)
        if not np.array_equal(y, out["test"][0]):
            raise GraphsimInputError(f"{run}: the rotated world gave other windows than the original")
        out[f"rot{deg:g}"] = (y, z)
    for name, (path, split) in ood.items():
        out[name] = _logits(run, path, split, cache)
    return out


def cross_validated_nll(method: Calibration, labels: np.ndarray, logits: np.ndarray) -> float:
    """Two-fold NLL of ``method`` on the validation windows: fitted on each half (in storage order, so
    mostly whole logs, whose overlapping windows would otherwise leak across folds), scored on the other;
    compares calibrations of different sizes on validation alone."""
    half = labels.size // 2
    folds = (slice(0, half), slice(half, None))
    total = 0.0
    for fit, held in (folds, folds[::-1]):
        calibration = fit_calibration(method, labels[fit], logits[fit])
        total += mean_nll(labels[held], calibration.logits(logits[held])) * labels[held].size
    return total / labels.size


def bench_variants(
    run: Path, scores: Scores, calibrations: list[Calibration], rules: list[ThresholdRule]
) -> list[dict[str, Any]]:
    """One result per (calibration, rule) of ``run``'s ``scores`` (see the module docstring)."""
    results = []
    val_y, val_z = scores["val"]
    for method in calibrations:
        calibration = fit_calibration(method, val_y, val_z)
        probs = {name: calibration.probabilities(z) for name, (_, z) in scores.items()}
        for rule in rules:
            threshold = choose_threshold(rule, 0.5, val_y, probs["val"])
            out: dict[str, Any] = {
                "run": str(run),
                "calibration": calibration.to_json_dict(),
                "threshold": threshold,
                "threshold_rule": rule.value,
            }
            for name, (y, z) in scores.items():
                m = binary_metrics(y, probs[name], threshold).to_json_dict()
                m["nll"] = mean_nll(y, calibration.logits(z))
                if name == "val":
                    m["cv_nll"] = cross_validated_nll(method, y, z)
                if name.startswith("rot"):
                    m["max_abs_dprob"] = float(np.abs(probs[name] - probs["test"]).max())
                    m["mean_abs_dprob"] = float(np.abs(probs[name] - probs["test"]).mean())
                out[name] = m
            results.append(out)
    return results


def plot_calibrations(all_scores: list[Scores], calibrations: list[Calibration], names: list[str], path: Path) -> Path:
    """Reliability diagram of each calibration (fitted per run on its validation split) on the data
    sets ``names``, every run's windows pooled."""
    curves = {}
    for method in calibrations:
        fitted = [fit_calibration(method, *scores["val"]) for scores in all_scores]
        for name in names:
            y = np.concatenate([scores[name][0] for scores in all_scores])
            p = np.concatenate([c.probabilities(s[name][1]) for c, s in zip(fitted, all_scores, strict=True)])
            curves[f"{name}, {method.value}"] = reliability(y, p)
    return plot_reliability(curves, path, title=f"Reliability ({len(all_scores)} runs pooled)")


def _group(result: dict[str, Any]) -> str:
    name = re.sub(r"-s\d+$", "", Path(result["run"]).name)
    return f"{name} | {result['calibration']['method']} | {result['threshold_rule']}"


def markdown(results: list[dict[str, Any]]) -> str:
    """Mean ± sample std per group (runs, calibration, rule) of the headline scores."""
    extra = [k for k in results[0] if k not in _RESERVED]
    cols = [*_COLUMNS]
    for k in extra:
        if k.startswith("rot"):
            cols += [(k, "roc_auc"), (k, "max_abs_dprob")]
        else:
            cols += [(k, "roc_auc"), (k, "precision"), (k, "recall"), (k, "ece")]
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        groups.setdefault(_group(r), []).append(r)
    head = "| runs | calibration | rule | seeds | threshold | " + " | ".join(f"{s} {m}" for s, m in cols) + " |"
    lines = [head, "|" + "---|" * (len(cols) + 5)]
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
    parser.add_argument(
        "--calibrations",
        nargs="+",
        default=[Calibration.NONE.value],
        choices=[c.value for c in Calibration],
        help="calibrations fitted on the validation split (none: the network as trained)",
    )
    parser.add_argument(
        "--rules",
        nargs="+",
        default=[ThresholdRule.VAL_MAX_F1.value],
        choices=[r.value for r in ThresholdRule if r is not ThresholdRule.FIXED],
        help="threshold rules, applied to the validation split",
    )
    parser.add_argument("--plot", type=Path, default=None, help="reliability diagram PNG")
    parser.add_argument("--plot-sets", nargs="+", default=["test"], help="data sets in the plot: test, --ood names")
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
    unknown = sorted(set(args.plot_sets) - {"test", *ood})
    if unknown:
        print(f"error: --plot-sets {', '.join(unknown)}: neither test nor an --ood name", file=sys.stderr)
        return 2
    cache = args.cache_dir or default_cache_dir()
    calibrations = [Calibration(c) for c in args.calibrations]
    rules = [ThresholdRule(r) for r in args.rules]
    results, all_scores = [], []
    try:
        for run in args.runs:
            all_scores.append(run_scores(run, args.data, args.rotate_deg, ood, cache))
            results.extend(bench_variants(run, all_scores[-1], calibrations, rules))
            if args.out:
                args.out.write_text(json.dumps(results, indent=1))
        if args.plot:
            plot_calibrations(all_scores, calibrations, args.plot_sets, args.plot)
    except GraphsimInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(results, indent=1))
    print(markdown(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
