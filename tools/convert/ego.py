"""The ego vehicle's box from its pose: datasets give the rear-axle pose, graphsim the box centre."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.tools.convert import quaternions
from graphsim.tools.convert.logdata import EgoTrajectory


@dataclass(frozen=True)
class EgoShape:
    """The ego vehicle's box relative to its pose (both datasets put the pose on the rear axle).

    Attributes:
        length_m: Box length, m.
        width_m: Box width, m.
        height_m: Box height, m.
        rear_axle_to_centre_m: Distance from the pose origin forward to the box centre, m.
    """

    length_m: float
    width_m: float
    height_m: float
    rear_axle_to_centre_m: float

    def __post_init__(self) -> None:
        if min(self.length_m, self.width_m, self.height_m) <= 0:
            raise GraphsimInputError(f"ego box sizes must be positive: {self}")


# Approximate published dimensions of the recording cars.
NUSCENES_EGO = EgoShape(length_m=4.084, width_m=1.730, height_m=1.562, rear_axle_to_centre_m=1.38)  # Renault Zoe
AV2_EGO = EgoShape(length_m=4.87, width_m=1.85, height_m=1.48, rear_axle_to_centre_m=1.43)  # Ford Fusion Hybrid


def ego_trajectory(
    timestamps_ns: np.ndarray, translation_m: np.ndarray, rotation: np.ndarray, shape: EgoShape
) -> EgoTrajectory:
    """Ego boxes from rear-axle poses.

    Args:
        timestamps_ns: (F,) int64 strictly increasing, ns.
        translation_m: (F, 3) pose origins in the map frame, m.
        rotation: (F, 4) pose quaternions [w, x, y, z].
        shape: The vehicle's box.
    """
    yaw = quaternions.yaw_rad(rotation)
    centre = np.asarray(translation_m, dtype=np.float64).copy()
    centre[:, 0] += shape.rear_axle_to_centre_m * np.cos(yaw)
    centre[:, 1] += shape.rear_axle_to_centre_m * np.sin(yaw)
    return EgoTrajectory(
        timestamps_ns=np.asarray(timestamps_ns, dtype=np.int64),
        xyz_m=centre,
        yaw_rad=yaw,
        size_m=np.array([shape.length_m, shape.width_m, shape.height_m]),
    )
