"""Seed ensembles on the leave-one-family-out folds: ``docs/results/lofo-ensembles.json``.

``python docs/results/lofo_ensembles.py --data DIR --cache-dir CACHE --out JSON NAME:FOLD=RUN,RUN,... ...``
scores each run folder on its fold's held-out family (the run's own data config: the same windows
``graphsim train`` tested it on) and the mean of the runs' uncalibrated logits, the ensemble.
ROC-AUC and PR-AUC of each member and of the ensemble; no threshold, nothing fitted.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from sklearn.metrics import average_precision_score, roc_auc_score

from graphsim.train.data.config import Split
from graphsim.train.eval.evaluate import load_scorer, raw_logits


def score(runs: list[Path], data: Path, cache: Path | None) -> dict:
    labels, logits = None, []
    for run in runs:
        y, z = raw_logits(run, data, Split.TEST, load_scorer(run).data_config, cache)
        if labels is not None and not np.array_equal(y, labels):
            raise SystemExit(f"{run}: other test windows than {runs[0]} (another fold?)")
        labels = y
        logits.append(z)
    mean = np.mean(logits, axis=0)
    return {
        "runs": [run.name for run in runs],
        "member_roc_auc": [float(roc_auc_score(labels, z)) for z in logits],
        "member_average_precision": [float(average_precision_score(labels, z)) for z in logits],
        "ensemble_roc_auc": float(roc_auc_score(labels, mean)),
        "ensemble_average_precision": float(average_precision_score(labels, mean)),
        "windows": len(labels),
        "positive": int(labels.sum()),
    }


def parse_group(spec: str) -> tuple[str, list[Path]]:
    """``NAME:FOLD=RUN,RUN,...`` as (``NAME:FOLD``, run folders), each holding a ``graphsim train`` run."""
    key, sep, runs = spec.partition("=")
    if not sep or key.count(":") != 1 or not all(key.split(":")) or not runs:
        raise SystemExit(f"{spec}: expected NAME:FOLD=RUN,RUN,...")
    folders = [Path(r) for r in runs.split(",")]
    for run in folders:
        if not (run / "metrics.json").is_file():
            raise SystemExit(f"{spec}: {run} is not a graphsim train run folder (no metrics.json)")
    return key, folders


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--cache-dir", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("groups", nargs="+", help="NAME:FOLD=RUN,RUN,...")
    args = parser.parse_args(argv)
    groups = dict(parse_group(spec) for spec in args.groups)
    try:
        out = json.loads(args.out.read_text()) if args.out.is_file() else {}
    except ValueError as err:
        raise SystemExit(f"{args.out}: not JSON ({err})") from None
    for key, runs in groups.items():
        out[key] = score(runs, args.data, args.cache_dir)
        print(key, f"members {np.mean(out[key]['member_roc_auc']):.3f}", f"ensemble {out[key]['ensemble_roc_auc']:.3f}")
    args.out.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
