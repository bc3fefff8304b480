"""Leave-one-family-out results: add run folders to ``lofo-default.json``, recompute its summary and
paired differences, and draw ``lofo_default.png``.

``python docs/results/lofo_summary.py JSON PNG [ROW:FOLD:SEED=RUN_DIR[+EVAL_JSON] ...]`` reads each run's
``metrics.json`` (``graphsim train``'s; with ``+EVAL_JSON`` the held-out metrics come from that
``graphsim eval --test-family FOLD`` report instead, refused unless its split, run folder name and
held-out family match: a run trained on a larger benchmark, scored on the 14-scene benchmark's held-out
windows), stores it under ``ROW-FOLD-sSEED``, then writes per row and
fold the mean, sample standard deviation and count of held-out ROC-AUC and PR-AUC (and of the
validation ROC-AUC and PR-AUC, and the gap validation − held-out ROC-AUC), the differences paired
by seed against Social-STGCNN-adapted (``sstgcnn``; ``sstgcnn_data_x2`` / ``_x4`` on twice / four times the scenes), the
complete model (and its refit under ``PREPROCESS_VERSION`` 2, ``complete_v2``), the kerb-only recipe
(``narrow_map``), the ego-path recipe (``narrow_map_ego_path``) and the shipped ``default``'s recipe
(``narrow_map_ego_path_ema``) of the same fold, and a
bar per row and fold with every seed as a dot.
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

# The held-out families of the leave-one-family-out split, in table order.
FOLDS = ("spider", "random", "roundabout")
ROWS = {
    "complete": "Graph-SIM complete",
    "sstgcnn": "Social-STGCNN-adapted",
    "map": "+ map context",
    "narrow_map": "+ map context, narrow widths (kerb-only recipe)",
    "narrow_loc_map": "kerb-only recipe, location-only nodes",
    "narrow_map_mirror": "kerb-only recipe + mirror augmentation",
    "narrow_map_dropout": "kerb-only recipe, dropout 0.2",
    "narrow_map_wd": "kerb-only recipe, weight decay 1e-3",
    "narrow_map_cosine": "kerb-only recipe, cosine learning rate",
    "narrow_map_distilled": "kerb-only recipe distilled from its 3 seeds",
    "narrow_map_ema": "kerb-only recipe, weight averaging (EMA)",
    "narrow_map_ema_mirror": "kerb-only recipe, EMA + mirror augmentation",
    "narrow_map_epochs6": "kerb-only recipe, 6 epochs",
    "narrow_map_ego_path": "kerb-only recipe + ego path",
    "narrow_map_ego_path_ema": "ego-path recipe + weight averaging (EMA): the default",
    "narrow_map_ego_path_mirror": "ego-path recipe + mirror augmentation (no EMA)",
    "narrow_map_ego_path_ema_mirror": "the default's recipe (EMA) + mirror augmentation",
    "narrow_map_ego_path_ema_epochs2": "the default's recipe, 2 epochs",
    "narrow_map_ego_path_ema_epochs4": "the default's recipe, 4 epochs",
    "narrow_map_ego_path_ema_tiny": "the default's recipe at tiny widths",
    "narrow_map_ego_path_ema_mirror_side": "the default's recipe + mirror + driving-side input",
    "narrow_map_ego_path_ema_data_x05": "the default's recipe, half the training scenes",
    "narrow_map_ego_path_ema_data_x2": "the default's recipe, twice the training scenes",
    "narrow_map_ego_path_ema_data_x4": "the default's recipe, four times the training scenes",
    "sstgcnn_data_x2": "Social-STGCNN-adapted, twice the training scenes",
    "sstgcnn_data_x4": "Social-STGCNN-adapted, four times the training scenes",
    "p99": "p99 scales",
    "complete_rerun": "Graph-SIM complete, rerun",
    "paper_width": "Graph-SIM complete, paper widths",
    "sstgcnn_compact": "Social-STGCNN-adapted, compact widths",
    "loc_importance": "location-only nodes on Graph-SIM's graph",
    "invdist_lap": "35 features on the baseline's graph",
    "off_target": "target section off",
    "off_ego": "ego section off",
    "off_pedestrian": "pedestrian section off",
    "off_vehicle": "vehicle section off",
    "off_bicycle": "bicycle section off",
    "off_ped_veh": "pedestrian + vehicle sections off",
    "noclust": "clustering: none",
    "invdist": "edges: inverse distance",
    "flipped": "importance sign flipped",
    "graph_ped": "Graph+Ped. (no ego stream)",
    "graph_veh": "Graph+Veh. (no pedestrian stream)",
    # the complete model and its ablations refitted under PREPROCESS_VERSION 2 (spider, roundabout)
    "complete_v2": "Graph-SIM complete (v2 preprocessing)",
    "off_target_v2": "target section off (v2)",
    "off_ego_v2": "ego section off (v2)",
    "off_pedestrian_v2": "pedestrian section off (v2)",
    "off_vehicle_v2": "vehicle section off (v2)",
    "off_bicycle_v2": "bicycle section off (v2)",
    "graph_veh_v2": "Graph+Veh. (v2)",
    "noclust_v2": "clustering: none (v2)",
    "invdist_v2": "edges: inverse distance (v2)",
    "p99_v2": "p99 scales (v2)",
}


# the rows every other row is compared with, seed by seed
PAIRED_AGAINST = (
    "sstgcnn",
    "sstgcnn_data_x2",
    "sstgcnn_data_x4",
    "complete",
    "complete_v2",
    "narrow_map",
    "narrow_map_ego_path",
    "narrow_map_ego_path_ema",
)


def _stats(values: list[float]) -> list[float]:
    """[mean, sample std (0 for one value), count]."""
    return [statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0, len(values)]


def add_run(runs: dict, spec: str) -> None:
    """Store ``ROW:FOLD:SEED=RUN_DIR``'s metrics."""
    key, sep, run_dir = spec.partition("=")
    parts = key.split(":")
    if not sep or not run_dir or len(parts) != 3 or not parts[2].isdigit():
        raise SystemExit(f"{spec}: expected ROW:FOLD:SEED=RUN_DIR with an integer SEED")
    row, fold, seed = parts
    if row not in ROWS:
        raise SystemExit(f"{spec}: unknown row '{row}' (known: {', '.join(ROWS)})")
    if fold not in FOLDS:
        raise SystemExit(f"{spec}: unknown fold '{fold}' (known: {', '.join(FOLDS)})")
    run_dir, _, eval_json = run_dir.partition("+")
    metrics = Path(run_dir) / "metrics.json"
    try:
        m = json.loads(metrics.read_text())
        test = m["metrics"]["test"]
        if eval_json:
            metrics = Path(eval_json)
            report = json.loads(metrics.read_text())
            if report["split"] != "test" or Path(report["model"]).name != Path(run_dir).name:
                raise ValueError(f"not the test split of {run_dir}")
            if report.get("test_family") != fold:
                raise ValueError(f"held-out family {report.get('test_family')!r}, not {fold!r}")
            test = report["metrics"]
        record = {
            "row": row,
            "fold": fold,
            "seed": int(seed),
            "test": test,
            "val": m["metrics"]["val"],
            "stats": m["stats"],
            "prepare_wall_s": m["prepare_wall_s"],
            "train_wall_s": m["train_wall_s"],
            "epochs": m["epochs"],
        }
    except (OSError, ValueError, KeyError, TypeError) as err:
        what = "graphsim train metrics.json or eval report"
        raise SystemExit(f"{metrics}: not a {what} ({type(err).__name__}: {err})") from None
    runs[f"{row}-{fold}-s{seed}"] = record


def summarise(runs: dict) -> tuple[dict, dict]:
    """Per row and fold statistics, and paired differences of held-out ROC-AUC by seed."""
    by: dict[tuple[str, str], dict[int, dict]] = {}
    for r in runs.values():
        by.setdefault((r["row"], r["fold"]), {})[r["seed"]] = r
    summary: dict = {}
    for (row, fold), seeds in sorted(by.items()):
        order = sorted(seeds)
        summary.setdefault(row, {})[fold] = {
            "seeds": order,
            "roc_auc": _stats([seeds[s]["test"]["roc_auc"] for s in order]),
            "average_precision": _stats([seeds[s]["test"]["average_precision"] for s in order]),
            "val_roc_auc": _stats([seeds[s]["val"]["roc_auc"] for s in order]),
            "val_average_precision": _stats([seeds[s]["val"]["average_precision"] for s in order]),
            "gap_val_minus_test_roc_auc": _stats(
                [seeds[s]["val"]["roc_auc"] - seeds[s]["test"]["roc_auc"] for s in order]
            ),
        }
    paired: dict = {}
    for against in PAIRED_AGAINST:
        for (row, fold), seeds in sorted(by.items()):
            other = by.get((against, fold), {})
            common = sorted(set(seeds) & set(other))
            if row != against and common:
                deltas = [seeds[s]["test"]["roc_auc"] - other[s]["test"]["roc_auc"] for s in common]
                val_deltas = [seeds[s]["val"]["roc_auc"] - other[s]["val"]["roc_auc"] for s in common]
                paired.setdefault(against, {}).setdefault(row, {})[fold] = {
                    "seeds": common,
                    "delta": _stats(deltas),
                    "delta_val": _stats(val_deltas),
                }
    return summary, paired


def plot(runs: dict, summary: dict, png: Path) -> None:
    """A horizontal bar per row and fold (mean held-out ROC-AUC), each seed a dot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folds = sorted({r["fold"] for r in runs.values()}, key=FOLDS.index)
    bars = [(row, fold) for fold in folds for row in ROWS if fold in summary.get(row, {})]
    fig, ax = plt.subplots(figsize=(9, 0.32 * len(bars) + 1.2))
    for k, (row, fold) in enumerate(bars):
        y = len(bars) - 1 - k
        colour = f"C{folds.index(fold)}"
        ax.barh(y, summary[row][fold]["roc_auc"][0], 0.7, color=colour, alpha=0.6 if row != "complete" else 1.0)
        seeds = [r["test"]["roc_auc"] for r in runs.values() if r["row"] == row and r["fold"] == fold]
        ax.plot(seeds, [y] * len(seeds), "k.", ms=5)
    ax.set_yticks(range(len(bars)), [f"{ROWS[row]} ({fold})" for row, fold in reversed(bars)], fontsize=8)
    ax.axvline(0.90, color="grey", ls="--", lw=1, label="goal 0.90")
    for f, fold in enumerate(folds):
        if fold in summary.get("complete", {}):
            ax.axvline(summary["complete"][fold]["roc_auc"][0], color=f"C{f}", lw=1, ls=":", label=f"complete ({fold})")
    lowest = min(summary[row][fold]["roc_auc"][0] for row, fold in bars)
    highest = max(max(r["test"]["roc_auc"] for r in runs.values()), 0.94)
    ax.set_xlim(min(0.80, lowest - 0.01), highest + 0.01)  # every row and seed stays on the plot
    ax.set_xlabel("held-out family ROC-AUC")
    ax.set_title("Leave one layout family out (default benchmark); dots: seeds", fontsize=10)
    ax.legend(loc="center right", fontsize=7)  # the middle rows end below 0.90
    fig.tight_layout()
    fig.savefig(png, dpi=110)


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    path, png = Path(argv[0]), Path(argv[1])
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise SystemExit(f"{path}: cannot read ({type(err).__name__}: {err})") from None
    if not isinstance(data, dict) or not isinstance(data.get("runs"), dict):
        raise SystemExit(f"{path}: not a results JSON (no 'runs' object)")
    for spec in argv[2:]:
        add_run(data["runs"], spec)
    summary, paired = summarise(data["runs"])
    data = {"runs": data["runs"], "summary": summary, "paired_roc_auc": paired}
    path.write_text(json.dumps(data, indent=1) + "\n")
    plot(data["runs"], summary, png)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
