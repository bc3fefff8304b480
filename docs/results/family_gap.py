"""Generalisation gap per layout family, on matched windows: ``docs/results/family-gap.json``.

``python docs/results/family_gap.py --data DIR --cache-dir CACHE --out JSON [--plot PNG] NAME=RUN,RUN,... ...``
scores each run folder on the windows of its own validation and test splits (the run's data config:
the windows ``graphsim train`` validated and tested it on), per scene of a ``graphsim sim``
benchmark, with its uncalibrated logits (ROC-AUC and PR-AUC need no threshold, nothing is fitted); a
scene whose windows are all of one class has no score.

A scene held out of a by-scene fit, whose family the fit saw in its other scenes, and the same
scene in the leave-one-family-out fold of that family, which never saw the family, carry the same
windows: the difference between the two fits' scores there is the cost of an unseen layout family
alone, free of how hard that family's scenes are. The plot draws, per scene that more than one group
scored, every group's mean with its seeds as dots.
"""

from __future__ import annotations

import argparse
import json
import statistics
from collections import defaultdict
from pathlib import Path

import numpy as np
from sklearn.metrics import average_precision_score, roc_auc_score

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.dataset_manifest import MANIFEST_NAME
from graphsim.train.data.config import Split
from graphsim.train.data.windows import prepare_dataset
from graphsim.train.eval.evaluate import eval_data_config, load_scorer


def scene_of_logs(data_dir: Path) -> dict[str, str]:
    """Log path (relative to ``data_dir``) → ``"<family> scene <n>"`` from the benchmark manifest."""
    path = data_dir / MANIFEST_NAME
    if not path.is_file():
        raise SystemExit(f"{path}: no benchmark manifest (a `graphsim sim` output folder is needed)")
    manifest = json.loads(path.read_text())
    # a benchmark from a network file (``sim --net``) has one layout and no family
    return {
        entry["file"]: f"{scene.get('layout', {}).get('family', 'network file')} scene {scene['scene']}"
        for scene in manifest["scenes"]
        for entry in scene["logs"]
    }


def run_scores(run: Path, data_dir: Path, cache_dir: Path | None) -> dict[str, dict]:
    """ROC-AUC / PR-AUC of one run per scene of its validation and test splits."""
    scorer = load_scorer(run)
    if scorer.raw_logits is None:
        raise SystemExit(f"{run}: raw logits need a torch run folder")
    scenes = scene_of_logs(data_dir)
    config = eval_data_config(scorer, None)
    # a fold's held-out family is its test split; its validation scenes belong to the other families
    splits = [Split.TEST] if config.test_family else None
    data = prepare_dataset(data_dir, scorer.preprocess, config, cache_dir, False, splits)
    out: dict[str, dict] = {}
    for split in (Split.VAL, Split.TEST):
        if split not in data.splits:
            continue
        ws = data.get(split)
        logits = scorer.raw_logits(ws, 256)
        # one lookup per pedestrian ("<log>::<track>"), then per window through its pedestrian index
        scene = np.array([scenes[key.split("::")[0]] for key in ws.pedestrian_keys], dtype=object)[ws.pedestrian]
        for name in np.unique(scene):
            at = scene == name
            y, z = ws.labels[at], logits[at]
            if 0 < y.sum() < len(y):
                out[str(name)] = {
                    "split": split.value,
                    "roc_auc": float(roc_auc_score(y, z)),
                    "average_precision": float(average_precision_score(y, z)),
                    "windows": int(at.sum()),
                    "positive": int(y.sum()),
                }
    return out


def summarise(per_run: dict[str, dict[str, dict]]) -> dict[str, dict]:
    """Mean and sample standard deviation over runs, per scene."""
    by_scene: dict[str, list[dict]] = defaultdict(list)
    for scores in per_run.values():
        for scene, s in scores.items():
            by_scene[scene].append(s)
    summary = {}
    for scene, rows in sorted(by_scene.items()):
        roc = [r["roc_auc"] for r in rows]
        ap = [r["average_precision"] for r in rows]
        summary[scene] = {
            "split": rows[0]["split"],
            "runs": len(rows),
            "roc_auc_mean": statistics.fmean(roc),
            "roc_auc_std": statistics.stdev(roc) if len(roc) > 1 else 0.0,
            "average_precision_mean": statistics.fmean(ap),
            "windows": rows[0]["windows"],
            "positive": rows[0]["positive"],
        }
    return summary


def plot(groups: dict[str, dict], path: Path) -> None:
    """Grouped bars per scene scored by more than one group."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(groups)
    scenes = sorted({s for g in groups.values() for s in g["summary"]})
    shared = [s for s in scenes if sum(s in groups[n]["summary"] for n in names) > 1]
    width = 0.8 / len(names)
    fig, ax = plt.subplots(figsize=(1.8 + 1.6 * len(shared), 3.6))
    for i, name in enumerate(names):
        x = [k + (i - (len(names) - 1) / 2) * width for k, s in enumerate(shared) if s in groups[name]["summary"]]
        have = [s for s in shared if s in groups[name]["summary"]]
        ax.bar(x, [groups[name]["summary"][s]["roc_auc_mean"] for s in have], width, label=name)
        for xi, s in zip(x, have, strict=True):
            dots = [r[s]["roc_auc"] for r in groups[name]["runs"].values() if s in r]
            ax.plot([xi] * len(dots), dots, "k.", markersize=4)
    ax.set_xticks(range(len(shared)), shared)
    ax.set_ylabel("ROC-AUC (same windows)")
    lowest = min(r[s]["roc_auc"] for g in groups.values() for r in g["runs"].values() for s in shared if s in r)
    ax.set_ylim(min(0.8, lowest - 0.01), 0.96)  # a scene far below the rest stays on the plot
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title("Held-out scene: family seen (by scene) vs family unseen (leave-one-family-out)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--cache-dir", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--plot", type=Path, help="PNG of the scenes more than one group scored")
    parser.add_argument("groups", nargs="*", help="NAME=RUN,RUN,... (none: re-plot the JSON)")
    args = parser.parse_args(argv)
    out = json.loads(args.out.read_text()) if args.out.is_file() else {}
    for spec in args.groups:
        name, sep, runs = spec.partition("=")
        if not sep or not name or not runs:
            parser.error(f"group '{spec}': expected NAME=RUN,RUN,...")
        try:
            per_run = {Path(r).name: run_scores(Path(r), args.data, args.cache_dir) for r in runs.split(",")}
        except GraphsimInputError as exc:
            raise SystemExit(f"group '{name}': {exc}") from None
        out[name] = {"runs": per_run, "summary": summarise(per_run)}
        for scene, s in out[name]["summary"].items():
            roc = f"{s['roc_auc_mean']:.3f} ± {s['roc_auc_std']:.3f}"
            print(f"{name:24s} {scene:24s} {s['split']:5s} {roc} (n={s['runs']})")
    args.out.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    if args.plot is not None:
        plot(out, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
