"""Index helpers for ragged groups held as flat numpy arrays (shared by lane queries and clustering)."""

from __future__ import annotations

import numpy as np


def repeat_arange(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For items with ``counts[i]`` entries each: the item index and 0-based entry index of every entry.

    Args:
        counts: (K,) non-negative int entry counts.

    Returns:
        ``item`` and ``k``, both (counts.sum(),) int64: entry e belongs to ``item[e]`` and is its
        ``k[e]``-th entry.
    """
    item = np.repeat(np.arange(counts.size), counts)
    return item, np.arange(item.size) - (np.cumsum(counts) - counts)[item]
