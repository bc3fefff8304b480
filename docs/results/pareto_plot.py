"""Out-of-distribution quality against frame latency: ``docs/results/pareto_ood_latency.png``.

``python docs/results/pareto_plot.py`` reads the generalisation bench (``generalisation-map.json``: held-out
families ROC-AUC per seed), the shipped files' evaluations and the interleaved frame comparisons
(``bench-reference-cpu/frame_compare_*.json``), and plots each model's families ROC-AUC (mean ± sample std over
seeds) against its (20, 100) frame: the median per-frame ratio to the previous ``default`` (mean of the rounds)
times that model's 4.96 ms CPU on the quiet host of 2026-12-21 (``docs/benchmarks.md`` "Runtime frame").
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

HERE = Path(__file__).parent
REFERENCE_FRAME_MS = 4.96  # the previous default's frame CPU median, quiet host, 2026-12-21
BUDGET_MS = 5.0
# label: (generalisation-map run prefix or an eval JSON, frame_compare model name)
POINTS = {
    "default's recipe (narrow + map context with the ego path, EMA)": ("RUNS/ego_path_ema-s", "ego-path + EMA default"),
    "the same without EMA": ("RUNS/ego_path-s", "ego-path default"),
    # the same graph as the default, so the default's frame
    "the default's recipe + mirror augmentation": ("RUNS/ego_path_ema_mirror-s", "ego-path + EMA default"),
    "narrow + map context (kerb, crosswalk only)": ("RUNS/narrow_map-s", "default"),
    "kerb-only int8 (u8s8-7bit)": ("bench-reference-cpu/eval_grid-default-int8_families.json", "default-int8"),
    "compact + map context": ("RUNS/ego_map-s", "compact + map context, seed 2 export"),
    "paper widths + map context": ("RUNS/paper_map-s", "paper widths + map context, seed 1 export"),
    "location-only nodes + map context (narrow)": (
        "RUNS/loc_map-s",
        "narrow + map context + location-only nodes, seed 1 export",
    ),
    "previous default (compact)": ("RUNS/ego-s", "previous default (git 3351f19:runtime/models/graphsim_default.onnx)"),
    "paper (map axes)": ("bench-reference-cpu/eval_paper_families.json", "paper"),
}


def _families(source: str, bench: list[dict]) -> list[float]:
    if source.endswith(".json"):
        return [json.loads((HERE / source).read_text())["metrics"]["roc_auc"]]
    return [e["families"]["roc_auc"] for e in bench if e["run"].startswith(source)]


def main() -> None:
    bench = json.loads((HERE / "generalisation-map.json").read_text())
    rounds = [
        r
        for f in sorted((HERE / "bench-reference-cpu").glob("frame_compare_*.json"))
        for r in json.loads(f.read_text())
    ]
    frames: dict[str, list[float]] = {}
    for r in rounds:  # every file's reference (first model) is the previous default
        for m in r["models"]:
            frames.setdefault(m["model"], []).append(m["ratio_to_first"]["median_of_frame_ratios"])
    ratio = {model: statistics.fmean(values) for model, values in frames.items()}
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for label, (source, model) in POINTS.items():
        auc = _families(source, bench)
        ms = ratio[model] * REFERENCE_FRAME_MS
        std = statistics.stdev(auc) if len(auc) > 1 else 0.0
        ax.errorbar(
            ms,
            statistics.fmean(auc),
            yerr=std,
            fmt="o",
            capsize=3,
            label=f"{label} ({len(auc)} seed{'s' * (len(auc) > 1)})",
        )
    ax.axvline(BUDGET_MS, color="grey", linestyle="--", linewidth=1)
    ax.text(BUDGET_MS, ax.get_ylim()[0], " 5 ms budget", color="grey", va="bottom", fontsize=8)
    cpu = rounds[0]["machine"]["cpu_model"]
    ax.set_xlabel("(20, 100) frame CPU ms, one thread (estimated for the quiet host)")
    ax.set_ylabel("held-out families ROC-AUC")
    ax.set_title(f"Out-of-distribution quality against frame latency ({cpu}, AVX2, no VNNI)", fontsize=10)
    ax.legend(fontsize=7, loc="center", bbox_to_anchor=(0.55, 0.45))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(HERE / "pareto_ood_latency.png", dpi=120)


if __name__ == "__main__":
    main()
