"""SUMO's pose conventions → graphsim's.

SUMO reports a vehicle's position at the centre of its *front bumper* and its heading in
compass degrees (0 = north, clockwise). graphsim wants the box centre and yaw in radians
counter-clockwise from +x. Pedestrians' positions are used as their centre (a person is
0.2 m long, so the distinction is below the perception noise).
"""

from __future__ import annotations

import numpy as np


def yaw_from_compass(angle_deg: np.ndarray) -> np.ndarray:
    """Compass degrees (0 = north, clockwise) → radians counter-clockwise from +x in [-π, π).

    Args:
        angle_deg: (...,) SUMO angles, degrees.

    Returns:
        (...,) yaw, rad.
    """
    yaw = np.radians(90.0 - np.asarray(angle_deg, dtype=np.float64))
    return (yaw + np.pi) % (2.0 * np.pi) - np.pi


def box_centre(front_xy_m: np.ndarray, yaw_rad: np.ndarray, length_m: np.ndarray) -> np.ndarray:
    """Box centre half a length behind the front bumper.

    Args:
        front_xy_m: (N, 2) SUMO positions (front bumper centre), m.
        yaw_rad: (N,) yaw, rad.
        length_m: (N,) vehicle lengths, m.

    Returns:
        (N, 2) box centres, m.
    """
    half = 0.5 * np.asarray(length_m, dtype=np.float64)
    heading = np.stack([np.cos(yaw_rad), np.sin(yaw_rad)], axis=-1)
    return np.asarray(front_xy_m, dtype=np.float64) - half[..., None] * heading
