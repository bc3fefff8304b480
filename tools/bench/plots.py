"""PNG plots of the benchmark JSON (matplotlib, from the ``train`` / ``dev`` extras)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from graphsim.runtime.common.errors import require_extra
from graphsim.runtime.common.timing import STAGES
from graphsim.tools.bench.machine import describe


def _pyplot() -> Any:
    """matplotlib.pyplot on the file-only Agg backend (the ``train`` extra)."""
    require_extra("matplotlib", "train")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt: Any, fig: Any, path: str | Path) -> Path:
    """Lay out, write ``fig`` as a PNG at ``path`` (parents created) and close it."""
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _case_labels(cases: list[dict[str, Any]]) -> list[str]:
    return [
        f"{Path(c['log']).stem}\nP≈{c['targets']:.0f}" if "log" in c else f"P={c['targets']}\nN={c['objects']}"
        for c in cases
    ]


def plot_preprocess(result: dict[str, Any], path: str | Path) -> Path:
    """Median and p99 preprocessing time per case (log scale)."""
    plt = _pyplot()
    cases = result["cases"]
    x = range(len(cases))
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.bar([i - 0.2 for i in x], [c["preprocess_ms"]["median"] for c in cases], width=0.4, label="median")
    ax.bar([i + 0.2 for i in x], [c["preprocess_ms"]["p99"] for c in cases], width=0.4, label="p99")
    ax.set_xticks(list(x), _case_labels(cases))
    ax.set_yscale("log")
    ax.set_ylabel("ms per window (one thread)")
    ax.set_title(f"Graph-SIM preprocessing, {result['windows']} windows per case\n{describe(result['machine'])}")
    ax.legend()
    return _save(plt, fig, path)


def plot_runtime(result: dict[str, Any], path: str | Path) -> Path:
    """Stacked median stage times per case (onnxruntime) beside torch eager's median total."""
    plt = _pyplot()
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
    ax.set_title(f"graphsim runtime latency per frame (median)\n{describe(result['machine'])}")
    ax.legend(fontsize=8)
    return _save(plt, fig, path)


def plot_latency(samples_ms: np.ndarray, result: dict[str, Any], path: str | Path) -> Path:
    """Per-frame end-to-end latency over the run and its distribution, as a PNG.

    Args:
        samples_ms: (F,) latencies in send order, ms.
        result: The bench result (for the title).
        path: Output ``.png``.
    """
    plt = _pyplot()
    fig, (ax_t, ax_c) = plt.subplots(1, 2, figsize=(11, 4))
    # Samples are in send order, all vehicles of a tick together; the first 5 ticks are untimed.
    tick_s = np.arange(samples_ms.size) / result["vehicles"] / result["rate_hz"] + 5 / result["rate_hz"]
    ax_t.plot(tick_s, samples_ms, lw=0.8)
    ax_t.set(xlabel="time since the first frame, s", ylabel="publish → prediction, ms", yscale="log")
    ordered = np.sort(samples_ms)
    ax_c.plot(ordered, np.arange(1, ordered.size + 1) / max(ordered.size, 1))
    ax_c.axvline(10.0, color="grey", ls="--", lw=0.8, label="10 ms goal (p99)")
    ax_c.set(xlabel="publish → prediction, ms", ylabel="fraction of frames", xscale="log")
    ax_c.legend()
    lat = result["latency_ms"]
    fig.suptitle(
        f"graphsim-stream over zenoh, {result['pedestrians']} pedestrians / {result['objects']} objects at "
        f"{result['rate_hz']:g} Hz: median {lat['median']:.2f} ms, p99 {lat['p99']:.2f} ms"
    )
    return _save(plt, fig, path)
