"""PNG plots of the benchmark JSON (matplotlib, from the ``train`` / ``dev`` extras)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from graphsim.runtime.errors import require_extra
from graphsim.runtime.timing import STAGES


def _case_labels(cases: list[dict[str, Any]]) -> list[str]:
    return [f"P={c['targets']}\nN={c['objects']}" for c in cases]


def plot_preprocess(result: dict[str, Any], path: str | Path) -> Path:
    """Median and p99 preprocessing time per case (log scale)."""
    require_extra("matplotlib", "train")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = result["cases"]
    x = range(len(cases))
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.bar([i - 0.2 for i in x], [c["preprocess_ms"]["median"] for c in cases], width=0.4, label="median")
    ax.bar([i + 0.2 for i in x], [c["preprocess_ms"]["p99"] for c in cases], width=0.4, label="p99")
    ax.set_xticks(list(x), _case_labels(cases))
    ax.set_yscale("log")
    ax.set_ylabel("ms per window (one thread)")
    ax.set_title(f"Graph-SIM preprocessing, {result['windows']} windows per case")
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_runtime(result: dict[str, Any], path: str | Path) -> Path:
    """Stacked median stage times per case (onnxruntime) beside torch eager's median total."""
    require_extra("matplotlib", "train")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = result["cases"]
    x = list(range(len(cases)))
    fig, ax = plt.subplots(figsize=(7, 4.5))
    bottom = [0.0] * len(cases)
    for stage in STAGES:
        values = [c[f"{stage}_ms"]["median"] for c in cases]
        ax.bar([i - 0.2 for i in x], values, width=0.4, bottom=bottom, label=f"{stage} (onnxruntime)")
        bottom = [b + v for b, v in zip(bottom, values, strict=True)]
    if all(c.get("torch") for c in cases):
        ax.bar(
            [i + 0.2 for i in x],
            [c["torch"]["total_ms"]["median"] for c in cases],
            width=0.4,
            color="grey",
            label="total, torch eager",
        )
    ax.scatter(
        [i - 0.2 for i in x],
        [c["total_ms"]["p99"] for c in cases],
        marker="_",
        s=300,
        color="black",
        label="p99 total (onnxruntime)",
        zorder=3,
    )
    ax.scatter(
        [i - 0.2 for i in x],
        [c["total_cpu_ms"]["median"] for c in cases],
        marker="o",
        color="black",
        label="median thread CPU total (onnxruntime)",
        zorder=3,
    )
    ax.set_xticks(x, _case_labels(cases))
    ax.set_ylabel("ms per frame (one thread)")
    ax.set_title("graphsim runtime latency per frame (median)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
