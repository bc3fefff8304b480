"""One simulation step's road users, read from libsumo subscriptions in graphsim's conventions.

:func:`snapshot_world` turns SUMO's front-bumper positions and compass angles into box centres and
yaws (:mod:`graphsim.tools.sim.conventions`); :func:`tracked_objects` writes rows of a
:class:`World` as ``pb.TrackedObject`` messages, rounded as the logs store them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import ModuleType

import numpy as np

from graphsim.runtime.proto import pb
from graphsim.tools.sim.conventions import box_centre, yaw_from_compass

CATEGORY_OF_CLASS = {"pedestrian": pb.PEDESTRIAN, "bicycle": pb.BICYCLE}


@dataclass
class World:
    """All road users of one step, in graphsim conventions, sorted by track id.

    Attributes:
        timestamp_ns: Step time, ns.
        track_ids: (N,) ``veh:<id>`` / ``ped:<id>``.
        category: (N,) ``pb.Category`` values.
        xy_m: (N, 2) box centres, m.
        yaw_rad: (N,) headings, rad.
        speed_mps: (N,) speeds, m/s.
        size_m: (N, 3) length, width, height, m.
        road_id: (N,) SUMO edge the user is on ("" for vehicles).
        lane_pos_m: (N,) position along that edge, m (pedestrians only).
        yaw_rounded: (N,) yaw rounded as written, rad.
        vx_rounded: (N,) velocity x as written, m/s.
        vy_rounded: (N,) velocity y as written, m/s.
    """

    timestamp_ns: int
    track_ids: list[str]
    category: np.ndarray
    xy_m: np.ndarray
    yaw_rad: np.ndarray
    speed_mps: np.ndarray
    size_m: np.ndarray
    road_id: list[str]
    lane_pos_m: np.ndarray
    yaw_rounded: np.ndarray = field(init=False)
    vx_rounded: np.ndarray = field(init=False)
    vy_rounded: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.yaw_rounded = np.round(self.yaw_rad, 4)
        self.vx_rounded = np.round(self.speed_mps * np.cos(self.yaw_rad), 3)
        self.vy_rounded = np.round(self.speed_mps * np.sin(self.yaw_rad), 3)


def tracked_objects(world: World, rows: np.ndarray, xy_m: np.ndarray) -> list[pb.TrackedObject]:
    """Messages of world rows ``rows`` placed at ``xy_m`` ((K, 2), m); values rounded to mm / 0.1 mrad."""
    xy = np.round(xy_m, 3).tolist()
    yaw = world.yaw_rounded[rows].tolist()
    vx = world.vx_rounded[rows].tolist()
    vy = world.vy_rounded[rows].tolist()
    cat = world.category[rows].tolist()
    size = world.size_m[rows].tolist()
    ids = world.track_ids
    return [
        pb.TrackedObject(
            track_id=ids[r], category=cat[k], x=xy[k][0], y=xy[k][1], yaw=yaw[k], vx=vx[k], vy=vy[k],
            length=size[k][0], width=size[k][1], height=size[k][2],
        )
        for k, r in enumerate(rows.tolist())
    ]  # fmt: skip


class Catalogue:
    """Per-type sizes and classes, read once from libsumo."""

    def __init__(self, traci: ModuleType) -> None:
        self._traci = traci
        self._types: dict[str, tuple[int, float, float, float]] = {}

    def of(self, type_id: str) -> tuple[int, float, float, float]:
        if type_id not in self._types:
            vt = self._traci.vehicletype
            category = CATEGORY_OF_CLASS.get(vt.getVehicleClass(type_id), pb.VEHICLE)
            self._types[type_id] = (category, vt.getLength(type_id), vt.getWidth(type_id), vt.getHeight(type_id))
        return self._types[type_id]


def snapshot_world(traci: ModuleType, tc: ModuleType, now_s: float, static: dict, dropped: set[str]) -> World:
    """Snapshot every subscribed road user (teleported vehicles and riding persons left out)."""
    rows: list[tuple] = []
    for vid, r in traci.vehicle.getAllSubscriptionResults().items():
        tid = f"veh:{vid}"
        if tid in dropped or tid not in static:
            continue
        rows.append((tid, r[tc.VAR_POSITION], r[tc.VAR_ANGLE], r[tc.VAR_SPEED], "", 0.0))
    for pid, r in traci.person.getAllSubscriptionResults().items():
        if r[tc.VAR_VEHICLE]:
            continue
        rows.append(
            (
                f"ped:{pid}",
                r[tc.VAR_POSITION],
                r[tc.VAR_ANGLE],
                r[tc.VAR_SPEED],
                r[tc.VAR_ROAD_ID],
                r[tc.VAR_LANEPOSITION],
            )
        )
    rows.sort(key=lambda row: row[0])
    n = len(rows)
    meta = np.array([static[row[0]] for row in rows], dtype=np.float64).reshape(n, 4)
    front = np.array([row[1][:2] for row in rows], dtype=np.float64).reshape(n, 2)
    yaw = yaw_from_compass(np.array([row[2] for row in rows], dtype=np.float64))
    category = meta[:, 0].astype(np.int64)
    # vehicles: SUMO's position is the front bumper; persons: their centre
    length = np.where(category == pb.PEDESTRIAN, 0.0, meta[:, 1])
    return World(
        timestamp_ns=round(now_s * 1e9),
        track_ids=[row[0] for row in rows],
        category=category,
        xy_m=box_centre(front, yaw, length),
        yaw_rad=yaw,
        speed_mps=np.array([row[3] for row in rows], dtype=np.float64),
        size_m=meta[:, 1:4],
        road_id=[row[4] for row in rows],
        lane_pos_m=np.array([row[5] for row in rows], dtype=np.float64),
    )
