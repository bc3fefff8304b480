"""The leave-one-family-out learning curve: held-out ROC-AUC against the number of training windows.

``python docs/results/data_scale_plot.py docs/results/lofo-default.json docs/results/lofo_data_scale.png``
draws, per fold, the shipped recipe on half, the same, twice and four times the benchmark's scenes, and
Social-STGCNN-adapted on the same, twice and four times (mean over seeds, error bars one sample standard
deviation, x the rows' mean training windows; rows of ``lofo_summary.py``).
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

FOLDS = ("spider", "random", "roundabout")
CURVES = {
    "Graph-SIM, the default's recipe": (
        "narrow_map_ego_path_ema_data_x05",
        "narrow_map_ego_path_ema",
        "narrow_map_ego_path_ema_data_x2",
        "narrow_map_ego_path_ema_data_x4",
    ),
    "Social-STGCNN-adapted": ("sstgcnn", "sstgcnn_data_x2", "sstgcnn_data_x4"),
}


def curve(runs: dict, rows: tuple[str, ...], fold: str) -> list[tuple[float, float, float]]:
    """(mean training windows, mean held-out ROC-AUC, its sample std) per row present for ``fold``."""
    points = []
    for row in rows:
        rs = [r for r in runs.values() if r["row"] == row and r["fold"] == fold]
        if not rs:
            continue
        auc = [r["test"]["roc_auc"] for r in rs]
        spread = statistics.stdev(auc) if len(auc) > 1 else 0.0
        points.append((statistics.mean(r["stats"]["train_windows"] for r in rs), statistics.mean(auc), spread))
    return points


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    path, png = Path(argv[0]), Path(argv[1])
    try:
        runs = json.loads(path.read_text())["runs"]
    except (OSError, ValueError, KeyError) as err:
        raise SystemExit(f"{path}: not a leave-one-family-out results JSON ({type(err).__name__}: {err})") from None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(FOLDS), figsize=(11, 3.6), sharey=True)
    for ax, fold in zip(axes, FOLDS, strict=True):
        for k, (label, rows) in enumerate(CURVES.items()):
            pts = curve(runs, rows, fold)
            if pts:
                x, y, e = zip(*pts, strict=True)
                ax.errorbar(x, y, yerr=e, marker="o", capsize=3, color=f"C{k}", label=label)
        ax.axhline(0.90, color="grey", ls="--", lw=1)
        ax.set_xscale("log")
        ax.set_title(f"held out: {fold}", fontsize=10)
        ax.set_xlabel("training windows")
    axes[0].set_ylabel("held-out family ROC-AUC")
    axes[0].legend(fontsize=8, loc="lower right")
    fig.suptitle("More training scenes, the same held-out windows (mean over seeds, ±1 std)", fontsize=10)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
