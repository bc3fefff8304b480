"""The paper's evaluation tables (Section V), trained and evaluated on any labelled logs.

Every row is a :class:`Variant`: a model choice, changes to the preprocessing (Table II and
the sign comparison) and to the model config (Tables I and III). Each variant is trained
once per seed on the training split and scored on the test split; the tables report
mean ± sample standard deviation over the seeds. The data split is the same for all seeds
(``DataConfig.split_seed``); the seed varies initialisation and batch order. The paper's
numbers (PePScenes, a different dataset) are printed beside ours for orientation only.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from graphsim.runtime.common.configio import to_dict, to_json
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import Clustering, ImportanceSign, PreprocessConfig
from graphsim.train.data.config import DataConfig, Split
from graphsim.train.data.windows import PreparedData, prepare_dataset
from graphsim.train.eval.metrics import METRIC_NAMES, binary_metrics, precision_recall_curve, roc_curve
from graphsim.train.fit.runs import fit
from graphsim.train.fit.trainer import TrainConfig
from graphsim.train.models.choice import ModelChoice, preprocess_for
from graphsim.train.models.config import DynamicsFeatures

LV = DynamicsFeatures.LOCATION_VELOCITY


@dataclass(frozen=True)
class Variant:
    """One trained configuration.

    Attributes:
        label: Row label.
        choice: Model to train.
        preprocess_changes: PreprocessConfig fields changed from the base config.
        model_overrides: ModelConfig fields changed from the defaults.
    """

    label: str
    choice: ModelChoice
    preprocess_changes: dict[str, Any] = field(default_factory=dict)
    model_overrides: dict[str, Any] = field(default_factory=dict)

    def preprocess(self, base: PreprocessConfig) -> PreprocessConfig:
        """The variant's preprocessing."""
        return preprocess_for(self.choice, dataclasses.replace(base, **self.preprocess_changes))


VARIANTS: dict[str, Variant] = {
    "sf_gru": Variant("SF-GRU", ModelChoice.SF_GRU),
    "social_stgcnn": Variant("Social-STGCNN", ModelChoice.SOCIAL_STGCNN),
    "graph_ped": Variant(
        "Graph-SIM Graph+Ped.", ModelChoice.GRAPHSIM, model_overrides={"ego_dynamics": DynamicsFeatures.NONE}
    ),
    "graph_veh": Variant(
        "Graph-SIM Graph+Veh.", ModelChoice.GRAPHSIM, model_overrides={"ped_dynamics": DynamicsFeatures.NONE}
    ),
    "complete": Variant("Graph-SIM complete", ModelChoice.GRAPHSIM),
    "sgraph_ri": Variant("S-Graph+RI", ModelChoice.GRAPHSIM, preprocess_changes={"clustering": Clustering.NONE}),
    "sgraph_ri_clust_no_orient": Variant(
        "S-Graph+RI+Clust. w/o Ped. Orient.",
        ModelChoice.GRAPHSIM,
        preprocess_changes={"clustering": Clustering.NO_PED_ORIENTATION},
    ),
    "ped_loc": Variant(
        "Ped. loc.",
        ModelChoice.GRAPHSIM,
        model_overrides={"ped_dynamics": DynamicsFeatures.LOCATION, "ego_dynamics": DynamicsFeatures.NONE},
    ),
    "ped_vel": Variant(
        "Ped. vel.",
        ModelChoice.GRAPHSIM,
        model_overrides={"ped_dynamics": DynamicsFeatures.VELOCITY, "ego_dynamics": DynamicsFeatures.NONE},
    ),
    "ped_lv_veh_loc": Variant(
        "Ped. loc./vel. + Veh. loc.",
        ModelChoice.GRAPHSIM,
        model_overrides={"ped_dynamics": LV, "ego_dynamics": DynamicsFeatures.LOCATION},
    ),
    "ped_lv_veh_vel": Variant(
        "Ped. loc./vel. + Veh. vel.",
        ModelChoice.GRAPHSIM,
        model_overrides={"ped_dynamics": LV, "ego_dynamics": DynamicsFeatures.VELOCITY},
    ),
    "sign_flipped": Variant(
        "complete, ImportanceSign.FLIPPED",
        ModelChoice.GRAPHSIM,
        preprocess_changes={"importance_sign": ImportanceSign.FLIPPED},
    ),
    "logreg": Variant("Logistic regression on dynamics (floor, ours)", ModelChoice.LOGREG),
}

# (row label, variant key, the paper's Acc / AUC / F1 / Prec on PePScenes or None)
PaperRow = tuple[str, str, tuple[float, float, float, float] | None]
TABLES: dict[str, tuple[str, list[PaperRow]]] = {
    "I": (
        "Table I: models",
        [
            ("SF-GRU", "sf_gru", (0.867, 0.683, 0.506, 0.672)),
            ("Social-STGCNN", "social_stgcnn", (0.874, 0.762, 0.613, 0.633)),
            ("Graph-SIM Graph+Ped.", "graph_ped", (0.805, 0.608, 0.349, 0.395)),
            ("Graph-SIM Graph+Veh.", "graph_veh", (0.916, 0.821, 0.730, 0.793)),
            ("Graph-SIM complete", "complete", (0.944, 0.858, 0.814, 0.921)),
            ("Logistic regression floor (ours)", "logreg", None),
        ],
    ),
    "II": (
        "Table II: graph ablation",
        [
            ("Social-STGCNN", "social_stgcnn", (0.874, 0.762, 0.613, 0.633)),
            ("S-Graph+RI", "sgraph_ri", (0.873, 0.861, 0.689, 0.583)),
            ("S-Graph+RI+Clust. w/o Ped. Orient.", "sgraph_ri_clust_no_orient", (0.941, 0.869, 0.811, 0.869)),
            ("S-Graph+RI+Clust.", "complete", (0.944, 0.858, 0.814, 0.921)),
        ],
    ),
    "III": (
        "Table III: dynamics ablation",
        [
            ("Ped. loc.", "ped_loc", (0.763, 0.500, 0.128, 0.167)),
            ("Ped. vel.", "ped_vel", (0.565, 0.614, 0.346, 0.232)),
            ("Ped. loc./vel.", "graph_ped", (0.805, 0.608, 0.349, 0.395)),
            ("Ped. loc./vel. + Veh. loc.", "ped_lv_veh_loc", (0.735, 0.587, 0.315, 0.278)),
            ("Ped. loc./vel. + Veh. vel.", "ped_lv_veh_vel", (0.820, 0.609, 0.352, 0.444)),
            ("Ped. loc./vel. + Veh. loc./vel.", "complete", (0.944, 0.858, 0.814, 0.921)),
        ],
    ),
    "sign": (
        "NOTES item 7: relative-importance sign convention (complete model)",
        [
            ("ImportanceSign.PAPER (literal formula)", "complete", None),
            ("ImportanceSign.FLIPPED", "sign_flipped", None),
        ],
    ),
}


def variants_for(tables: Sequence[str]) -> list[str]:
    """Variant keys the selected tables need, each once, in table order."""
    keys: list[str] = []
    for t in tables:
        if t not in TABLES:
            raise GraphsimInputError(f"unknown table '{t}': choose from {', '.join(TABLES)}")
        for _, key, _ in TABLES[t][1]:
            if key not in keys:
                keys.append(key)
    return keys


@dataclass
class VariantResult:
    """Test metrics of one variant over its seeds, and its first seed's probabilities (for the plots)."""

    variant: str
    label: str
    seeds: list[int] = field(default_factory=list)
    metrics: list[dict[str, float | int | None]] = field(default_factory=list)
    labels: np.ndarray | None = None
    probabilities: np.ndarray | None = None

    def summary(self, name: str) -> tuple[float, float]:
        """(mean, sample std) of metric ``name`` over seeds, NaN-safe (std 0 with one seed)."""
        vals = np.array([np.nan if m[name] is None else m[name] for m in self.metrics], dtype=np.float64)
        vals = vals[np.isfinite(vals)]
        if vals.size == 0:
            return math.nan, math.nan
        return float(vals.mean()), float(vals.std(ddof=1)) if vals.size > 1 else 0.0

    def to_json_dict(self) -> dict[str, Any]:
        """Per-seed metrics and their mean / std."""
        return {
            "label": self.label,
            "seeds": self.seeds,
            "per_seed": self.metrics,
            "mean": {n: _none(self.summary(n)[0]) for n in METRIC_NAMES},
            "std": {n: _none(self.summary(n)[1]) for n in METRIC_NAMES},
        }


def _none(x: float) -> float | None:
    return None if math.isnan(x) else x


def run_tables(
    data_dir: Path,
    out_dir: Path,
    train_config: TrainConfig,
    seeds: Sequence[int],
    tables: Sequence[str] = tuple(TABLES),
    base_preprocess: PreprocessConfig | None = None,
    data_config: DataConfig | None = None,
    cache_dir: Path | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Train and evaluate every variant the tables need; write JSON, Markdown and plots to ``out_dir``.

    Returns:
        The JSON report (also written to ``out_dir/tables.json``).
    """
    if not seeds:
        raise GraphsimInputError("at least one seed is needed")
    base = base_preprocess or PreprocessConfig()
    data_config = data_config or DataConfig()
    keys = variants_for(tables)
    results: dict[str, VariantResult] = {}
    # seed-major order with the outputs rewritten after every fit: an interrupted run still
    # leaves complete tables for the seeds it finished
    jobs = [(k, s) for s in seeds for k in keys]
    report: dict[str, Any] = {}
    data: PreparedData | None = None
    data_pre = ""
    bar = tqdm(jobs, desc="tables", unit="fit", disable=not progress)
    for key, seed in bar:
        variant = VARIANTS[key]
        pre = variant.preprocess(base)
        if data is None or data_pre != to_json(pre):
            # one prepared dataset in memory at a time; the others come back from the cache
            data = prepare_dataset(data_dir, pre, data_config, cache_dir, progress=False)
            data_pre = to_json(pre)
        bar.set_postfix(variant=key, seed=seed)
        model = fit(
            variant.choice, data, dataclasses.replace(train_config, seed=seed), variant.model_overrides, progress=False
        )
        test = data.get(Split.TEST)
        probs = model.predict(test, train_config.eval_batch_size)
        res = results.setdefault(key, VariantResult(key, variant.label))
        res.seeds.append(seed)
        res.metrics.append(binary_metrics(test.labels, probs, model.threshold).to_json_dict())
        if res.probabilities is None:
            res.labels, res.probabilities = test.labels, probs
        report = {
            "data": str(data_dir),
            "data_hash": data.data_hash,
            "stats": data.stats,
            "train_config": to_dict(train_config),
            "data_config": to_dict(data_config),
            "base_preprocess": to_dict(base),
            "seeds": list(seeds),
            "evaluated_split": Split.TEST.value,
            "complete": len(results) == len(keys) and all(len(r.seeds) == len(seeds) for r in results.values()),
            "variants": {k: r.to_json_dict() for k, r in results.items()},
            "tables": {
                t: {"title": TABLES[t][0], "rows": [[lbl, key] for lbl, key, _ in TABLES[t][1]]} for t in tables
            },
        }
        _write_outputs(report, results, tables, out_dir)
    bar.close()
    return report


def _write_outputs(report: dict[str, Any], results: dict[str, VariantResult], tables: Sequence[str], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "tables.json").write_text(json.dumps(report, indent=1))
    (out / "tables.md").write_text(tables_markdown(results, tables))
    for t in tables:
        plot_curves(results, t, out)


def _cell(res: VariantResult, name: str) -> str:
    mean, std = res.summary(name)
    if math.isnan(mean):
        return "n/a"
    return f"{mean:.3f}" if len(res.seeds) == 1 else f"{mean:.3f} ± {std:.3f}"


def tables_markdown(results: dict[str, VariantResult], tables: Sequence[str]) -> str:
    """The tables as Markdown: ours (mean ± std over seeds) beside the paper's PePScenes numbers."""
    lines = []
    for t in tables:
        title, rows = TABLES[t]
        lines += [
            f"### {title}",
            "",
            "Ours: test split, mean ± sample std over the seeds listed per row. "
            "Paper: PePScenes (a different dataset), for orientation only. "
            "AUC (thr.) = ROC-AUC on thresholded predictions (the paper's AUC); ROC-AUC on probabilities beside it, "
            "then average precision (PR-AUC) and the expected calibration error; thresholded metrics at each "
            "model's threshold (its train config's rule).",
            "",
            "| Row | Seeds | Acc | AUC (thr.) | F1 | Prec | Recall | ROC-AUC | PR-AUC | ECE "
            "| Paper Acc | Paper AUC | Paper F1 | Paper Prec |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for label, key, paper in rows:
            res = results.get(key)
            if res is None:
                lines.append(f"| {label} | not run yet |" + " |" * 12)
                continue
            ours = [
                str(len(res.seeds)),
                *[
                    _cell(res, n)
                    for n in (
                        "accuracy",
                        "auc_thresholded",
                        "f1",
                        "precision",
                        "recall",
                        "roc_auc",
                        "average_precision",
                        "ece",
                    )
                ],
            ]
            theirs = [f"{v:.3f}" for v in paper] if paper else ["—"] * 4
            lines.append("| " + " | ".join([label, *ours, *theirs]) + " |")
        lines.append("")
    return "\n".join(lines)


def plot_curves(results: dict[str, VariantResult], table: str, out_dir: Path) -> list[Path]:
    """ROC and precision–recall curves of a table's rows (first seed), as PNGs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    title, rows = TABLES[table]
    paths = []
    for kind in ("roc", "pr"):
        fig, ax = plt.subplots(figsize=(5.5, 5))
        for label, key, _ in rows:
            res = results.get(key)
            if res is None or res.labels is None or res.probabilities is None or np.unique(res.labels).size < 2:
                continue
            if kind == "roc":
                x, y = roc_curve(res.labels, res.probabilities)
            else:
                x, y = precision_recall_curve(res.labels, res.probabilities)
            ax.plot(x, y, label=f"{label} (seed {res.seeds[0]})")
        if kind == "roc":
            ax.plot([0, 1], [0, 1], color="grey", lw=0.8, ls="--")
            ax.set(xlabel="false positive rate", ylabel="true positive rate")
        else:
            ax.set(xlabel="recall", ylabel="precision")
        ax.set(title=f"{title} ({'ROC' if kind == 'roc' else 'precision–recall'})", xlim=(0, 1), ylim=(0, 1.02))
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="lower right" if kind == "roc" else "lower left")
        fig.tight_layout()
        path = out_dir / f"table_{table}_{kind}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        paths.append(path)
    return paths
