"""A synthetic street scene as protobuf frames, for feeding the real runtime preprocessing.

A two-lane road along x (offset to map coordinates ~1e3 m, like a real map frame) with the ego,
vehicles, bicycles and pedestrians that cross, walk along the sidewalk, stand, or appear part
way through the log (so some nodes are absent in some frames). Deterministic for a seed.
"""

import math

import numpy as np

from graphsim.runtime.proto import pb

ORIGIN = (1200.0, 3400.0)
FRAME_PERIOD_NS = 100_000_000


def lane_map(half_length_m: float = 150.0, lane_width_m: float = 3.5) -> pb.LaneMap:
    ox, oy = ORIGIN

    def line(y: float, reverse: bool) -> list[pb.Point2]:
        xs = np.linspace(-half_length_m, half_length_m, 7)
        xs = xs[::-1] if reverse else xs
        return [pb.Point2(x=ox + x, y=oy + y) for x in xs]

    lanes = [
        pb.Lane(id="east", centerline=line(-lane_width_m / 2, False), width=lane_width_m),
        pb.Lane(id="west", centerline=line(lane_width_m / 2, True), width=lane_width_m),
    ]
    corners = [(-half_length_m, -lane_width_m), (half_length_m, -lane_width_m), (half_length_m, lane_width_m)]
    corners.append((-half_length_m, lane_width_m))
    area = pb.Polygon(id="road", points=[pb.Point2(x=ox + x, y=oy + y) for x, y in corners])
    return pb.LaneMap(frame_id="map", lanes=lanes, drivable_areas=[area])


def _agents(rng: np.random.Generator, pedestrians: int, vehicles: int, bicycles: int) -> list[dict]:
    agents = [{"id": "ego", "cat": pb.VEHICLE, "xy": (-40.0, -1.75), "v": (8.0, 0.0), "size": (4.5, 1.9), "t0": 0}]
    for i in range(vehicles):
        east = i % 2 == 0
        agents.append(
            {
                "id": f"veh{i}",
                "cat": pb.VEHICLE,
                "xy": (rng.uniform(-90, 90), -1.75 if east else 1.75),
                "v": ((1 if east else -1) * rng.uniform(0.0, 12.0), 0.0),
                "size": (rng.uniform(4.0, 10.0), rng.uniform(1.8, 2.5)),
                "t0": 0,
            }
        )
    for i in range(bicycles):
        agents.append(
            {
                "id": f"bike{i}",
                "cat": pb.BICYCLE,
                "xy": (rng.uniform(-60, 60), -3.0),
                "v": (rng.uniform(2.0, 5.0), 0.0),
                "size": (1.8, 0.6),
                "t0": 0,
            }
        )
    for i in range(pedestrians):
        mode = i % 4
        side = 1.0 if rng.random() < 0.5 else -1.0
        x = rng.uniform(-70, 70)
        if mode == 0:  # crossing
            v = (rng.uniform(-0.3, 0.3), -side * rng.uniform(0.8, 1.6))
        elif mode == 1:  # along the sidewalk
            v = (rng.choice([-1.0, 1.0]) * rng.uniform(0.8, 1.5), 0.0)
        else:  # standing at the curb, or nearly
            v = (rng.uniform(-0.1, 0.1), rng.uniform(-0.05, 0.05))
        agents.append(
            {
                "id": f"ped{i:02d}",
                "cat": pb.PEDESTRIAN,
                "xy": (x, side * rng.uniform(4.5, 7.0)),
                "v": v,
                "size": (0.5, 0.5),
                "t0": int(rng.integers(0, 20)) if i % 5 == 4 else 0,
            }
        )
    return agents


def frames(num_frames: int = 60, pedestrians: int = 24, vehicles: int = 8, bicycles: int = 2, seed: int = 0):
    """``num_frames`` ``pb.TrackedObjects`` at 10 Hz."""
    rng = np.random.default_rng(seed)
    agents = _agents(rng, pedestrians, vehicles, bicycles)
    ox, oy = ORIGIN
    out = []
    for k in range(num_frames):
        t = k * FRAME_PERIOD_NS / 1e9
        objs = []
        for j, a in enumerate(agents):
            if k < a["t0"]:
                continue
            # a little heading wobble so orientations and speeds differ frame to frame
            wobble = 0.05 * math.sin(0.7 * k + j)
            vx, vy = a["v"]
            x = ox + a["xy"][0] + vx * t
            y = oy + a["xy"][1] + vy * t
            yaw = math.atan2(vy, vx) + wobble if abs(vx) + abs(vy) > 1e-6 else wobble
            objs.append(
                pb.TrackedObject(
                    track_id=a["id"], category=a["cat"], x=x, y=y, yaw=yaw, length=a["size"][0], width=a["size"][1]
                )
            )
        ego, rest = objs[0], objs[1:]
        out.append(
            pb.TrackedObjects(timestamp_ns=1_000_000_000 + k * FRAME_PERIOD_NS, frame_id="map", ego=ego, objects=rest)
        )
    return out
