"""The moving / stationary decision of Section III-B (speed ≥ a per-class threshold), robust to rounding.

Recorded positions are often quantised (SUMO writes centimetres), so a displacement of exactly the
threshold times the frame period is common: 2 cm per 0.1 s is the pedestrian threshold 0.2 m/s. Its
float64 length then lands a few ulps below or above the threshold depending on the map's axes,
and a rotated world would flip the flag (and the clustering group) of such an object. Speeds
within ``SPEED_TIE_MPS`` below the threshold count as equal to it: far below any physical speed
resolution, far above the ~1e-15 m/s a rigid motion of float64 positions changes a speed by.
"""

from __future__ import annotations

import numpy as np

SPEED_TIE_MPS = 1e-6


def is_moving(speed_mps: np.ndarray, threshold_mps: np.ndarray | float) -> np.ndarray:
    """``speed_mps >= threshold_mps`` with ties up to ``SPEED_TIE_MPS`` below counted as moving (bool)."""
    return speed_mps >= np.asarray(threshold_mps) - SPEED_TIE_MPS
