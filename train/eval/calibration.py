"""Calibration: expected calibration error and the reliability diagram.

Predicted probabilities are binned into equal-width bins over [0, 1]; a bin's gap is
|mean predicted probability - observed positive rate|, and the expected calibration error (ECE)
is the window-weighted mean gap. A class-weighted loss trains probabilities for a balanced
base rate, so its ECE on a split with another base rate is large by construction.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError

DEFAULT_BINS = 10


@dataclass(frozen=True)
class Reliability:
    """Per-bin calibration statistics.

    Attributes:
        edges: (B + 1,) bin edges over [0, 1].
        counts: (B,) windows per bin.
        mean_probability: (B,) mean predicted probability per bin (NaN when empty).
        positive_rate: (B,) observed positive rate per bin (NaN when empty).
    """

    edges: np.ndarray
    counts: np.ndarray
    mean_probability: np.ndarray
    positive_rate: np.ndarray

    @property
    def ece(self) -> float:
        """Expected calibration error: sum over bins of count / S × |mean p - positive rate|."""
        used = self.counts > 0
        gaps = np.abs(self.mean_probability[used] - self.positive_rate[used])
        return float((self.counts[used] * gaps).sum() / self.counts.sum())


def reliability(labels: np.ndarray, probabilities: np.ndarray, bins: int = DEFAULT_BINS) -> Reliability:
    """Bin ``probabilities`` (S,) into ``bins`` equal-width bins (p = 1 in the last bin)."""
    y = np.asarray(labels, dtype=np.float64).ravel()
    p = np.asarray(probabilities, dtype=np.float64).ravel()
    if y.shape != p.shape or y.size == 0 or bins < 1:
        raise GraphsimInputError(f"reliability needs equal non-empty labels / probabilities and bins >= 1, got {bins}")
    edges = np.linspace(0.0, 1.0, bins + 1)
    index = np.minimum((p * bins).astype(np.int64), bins - 1)
    counts = np.bincount(index, minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_p = np.bincount(index, weights=p, minlength=bins) / counts
        rate = np.bincount(index, weights=y, minlength=bins) / counts
    return Reliability(edges, counts, mean_p, rate)


def expected_calibration_error(labels: np.ndarray, probabilities: np.ndarray, bins: int = DEFAULT_BINS) -> float:
    """ECE over ``bins`` equal-width bins."""
    return reliability(labels, probabilities, bins).ece


def plot_reliability(curves: dict[str, Reliability], path: str | Path, title: str = "Reliability") -> Path:
    """A reliability-diagram PNG: observed positive rate against mean predicted probability per bin,
    one line per named curve (with its ECE), and the diagonal of perfect calibration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot([0, 1], [0, 1], color="grey", linestyle="--", linewidth=1, label="perfect calibration")
    for name, rel in curves.items():
        used = rel.counts > 0
        ax.plot(rel.mean_probability[used], rel.positive_rate[used], marker="o", label=f"{name} (ECE {rel.ece:.3f})")
    ax.set_xlabel("mean predicted probability")
    ax.set_ylabel("observed crossing rate")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
