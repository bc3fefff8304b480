"""Dataset category names -> graphsim :class:`Category`, documented in ``docs/converters.md``.

Static clutter (bollards, cones, signs, barriers) is kept as ``OTHER`` or dropped, by
:class:`ClutterPolicy`. A name not in a table is an error, never a silent ``OTHER``: a new
dataset release with new classes must be mapped on purpose.
"""

from __future__ import annotations

import enum

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.tracks import Category


class ClutterPolicy(enum.Enum):
    """What to do with static clutter classes."""

    OTHER = "other"  # keep as Category.OTHER (lossless; the model ignores OTHER)
    DROP = "drop"  # leave them out of the log


# None marks static clutter (ClutterPolicy decides).
NUSCENES_CATEGORIES: dict[str, Category | None] = {
    "human.pedestrian.adult": Category.PEDESTRIAN,
    "human.pedestrian.child": Category.PEDESTRIAN,
    "human.pedestrian.construction_worker": Category.PEDESTRIAN,
    "human.pedestrian.police_officer": Category.PEDESTRIAN,
    "human.pedestrian.wheelchair": Category.PEDESTRIAN,
    "human.pedestrian.personal_mobility": Category.PEDESTRIAN,
    # the person pushing a stroller is annotated on its own
    "human.pedestrian.stroller": Category.OTHER,
    "animal": Category.OTHER,
    "vehicle.car": Category.VEHICLE,
    "vehicle.truck": Category.VEHICLE,
    "vehicle.bus.bendy": Category.VEHICLE,
    "vehicle.bus.rigid": Category.VEHICLE,
    "vehicle.trailer": Category.VEHICLE,
    "vehicle.construction": Category.VEHICLE,
    "vehicle.emergency.ambulance": Category.VEHICLE,
    "vehicle.emergency.police": Category.VEHICLE,
    # motorcycles move with vehicle speeds and lanes
    "vehicle.motorcycle": Category.VEHICLE,
    "vehicle.bicycle": Category.BICYCLE,
    "movable_object.barrier": None,
    "movable_object.trafficcone": None,
    "movable_object.pushable_pullable": None,
    "movable_object.debris": None,
    "static_object.bicycle_rack": None,
}

AV2_CATEGORIES: dict[str, Category | None] = {
    "PEDESTRIAN": Category.PEDESTRIAN,
    "OFFICIAL_SIGNALER": Category.PEDESTRIAN,
    "WHEELCHAIR": Category.PEDESTRIAN,
    "REGULAR_VEHICLE": Category.VEHICLE,
    "LARGE_VEHICLE": Category.VEHICLE,
    "BUS": Category.VEHICLE,
    "SCHOOL_BUS": Category.VEHICLE,
    "ARTICULATED_BUS": Category.VEHICLE,
    "BOX_TRUCK": Category.VEHICLE,
    "TRUCK": Category.VEHICLE,
    "TRUCK_CAB": Category.VEHICLE,
    "VEHICULAR_TRAILER": Category.VEHICLE,
    "RAILED_VEHICLE": Category.VEHICLE,
    "MOTORCYCLE": Category.VEHICLE,
    # riders are annotated apart from what they ride; they take its category
    "MOTORCYCLIST": Category.VEHICLE,
    "BICYCLE": Category.BICYCLE,
    "BICYCLIST": Category.BICYCLE,
    "WHEELED_RIDER": Category.BICYCLE,
    "WHEELED_DEVICE": Category.OTHER,
    "STROLLER": Category.OTHER,
    "DOG": Category.OTHER,
    "ANIMAL": Category.OTHER,
    "BOLLARD": None,
    "CONSTRUCTION_CONE": None,
    "CONSTRUCTION_BARREL": None,
    "STOP_SIGN": None,
    "SIGN": None,
    "MOBILE_PEDESTRIAN_SIGN": None,
    "MOBILE_PEDESTRIAN_CROSSING_SIGN": None,
    "MESSAGE_BOARD_TRAILER": None,
    "TRAFFIC_LIGHT_TRAILER": None,
}


def map_category(table: dict[str, Category | None], name: str, clutter: ClutterPolicy, where: str) -> Category | None:
    """The graphsim category of a dataset class name, or ``None`` to drop the object.

    Args:
        table: :data:`NUSCENES_CATEGORIES` or :data:`AV2_CATEGORIES`.
        name: The dataset's class name.
        clutter: What static clutter becomes.
        where: File and record, for the error message.

    Raises:
        GraphsimInputError: ``name`` is not in ``table``.
    """
    if name not in table:
        raise GraphsimInputError(f"{where}: unknown category '{name}' (not in the documented category mapping)")
    category = table[name]
    if category is None:
        return Category.OTHER if clutter is ClutterPolicy.OTHER else None
    return category
