"""Synthetic street scenes for benchmarks and tests.

A small grid of two-lane roads (one lane per direction, right-hand traffic) with a crosswalk
on every arm of every intersection; vehicles drive along lanes, bicycles ride along the road
edge, pedestrians stand or walk on the sidewalks and some cross at the crosswalks. Motion is
constant velocity with a little position noise, which is all a latency benchmark needs; the
scenes carry no labels and are not training data.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.mcap_log import LogWriter
from graphsim.runtime.proto import pb

LANE_WIDTH_M = 3.5
SIDEWALK_OFFSET_M = LANE_WIDTH_M + 1.5  # sidewalk centre from the road centreline
CROSSWALK_WIDTH_M = 3.0
SCENE_RADIUS_M = 35.0  # objects start within this distance of the ego

PED_SIZE_M = (0.6, 0.6)
CAR_SIZE_M = (4.5, 1.9)
BIKE_SIZE_M = (1.8, 0.6)


@dataclass(frozen=True)
class GridSpec:
    """Geometry of the road grid.

    Attributes:
        intersections: Intersections per side (a square grid of ``intersections²``).
        spacing_m: Distance between neighbouring intersections, m.
        margin_m: Road length beyond the outer intersections, m.
    """

    intersections: int = 3
    spacing_m: float = 80.0
    margin_m: float = 60.0

    def __post_init__(self) -> None:
        if self.intersections < 1 or self.spacing_m <= 4 * LANE_WIDTH_M or self.margin_m < 0:
            raise GraphsimInputError(f"invalid grid spec {self}")

    @property
    def extent_m(self) -> tuple[float, float]:
        """(min, max) road coordinate along either axis, m."""
        return -self.margin_m, (self.intersections - 1) * self.spacing_m + self.margin_m


def _rect(pid: str, x0: float, y0: float, x1: float, y1: float) -> pb.Polygon:
    poly = pb.Polygon(id=pid)
    for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1)):
        poly.points.add(x=x, y=y)
    return poly


def grid_lane_map(spec: GridSpec | None = None) -> pb.LaneMap:
    """The lane map of a road grid.

    Roads run along x at ``y = j·spacing`` and along y at ``x = i·spacing``. Each road is cut
    at the intersections into segments; each segment has one lane per direction, offset half a
    lane width to the right of the road centreline, with successors / predecessors straight on.
    """
    spec = spec or GridSpec()
    lo, hi = spec.extent_m
    stops = [lo, *(k * spec.spacing_m for k in range(spec.intersections)), hi]
    lane_map = pb.LaneMap(frame_id="map")
    half = LANE_WIDTH_M / 2
    for axis in ("x", "y"):
        for j in range(spec.intersections):
            c = j * spec.spacing_m
            n_seg = len(stops) - 1
            for direction, offset in (("f", -half), ("b", half)):
                for k in range(n_seg):
                    a, b = (stops[k], stops[k + 1]) if direction == "f" else (stops[k + 1], stops[k])
                    # Right-hand traffic: forward (+axis) lanes lie on the right of the centreline.
                    off = offset if axis == "x" else -offset
                    pts = [(a, c + off), (b, c + off)] if axis == "x" else [(c + off, a), (c + off, b)]
                    lane = lane_map.lanes.add(id=f"{axis}{j}-{k}{direction}", width=LANE_WIDTH_M)
                    for x, y in pts:
                        lane.centerline.add(x=x, y=y)
                    nxt, prv = (k + 1, k - 1) if direction == "f" else (k - 1, k + 1)
                    if 0 <= nxt < n_seg:
                        lane.successors.append(f"{axis}{j}-{nxt}{direction}")
                    if 0 <= prv < n_seg:
                        lane.predecessors.append(f"{axis}{j}-{prv}{direction}")
            road = (
                _rect(f"road-{axis}{j}", lo, c - LANE_WIDTH_M, hi, c + LANE_WIDTH_M)
                if axis == "x"
                else _rect(f"road-{axis}{j}", c - LANE_WIDTH_M, lo, c + LANE_WIDTH_M, hi)
            )
            lane_map.drivable_areas.append(road)
    d0 = LANE_WIDTH_M + 2.0  # crosswalk's near edge from the intersection centre
    for i in range(spec.intersections):
        for j in range(spec.intersections):
            cx, cy = i * spec.spacing_m, j * spec.spacing_m
            w = LANE_WIDTH_M
            for side in (-1, 1):
                near, far = sorted((side * d0, side * (d0 + CROSSWALK_WIDTH_M)))
                lane_map.crosswalks.append(_rect(f"cw-{i}-{j}-x{side:+d}", cx + near, cy - w, cx + far, cy + w))
                lane_map.crosswalks.append(_rect(f"cw-{i}-{j}-y{side:+d}", cx - w, cy + near, cx + w, cy + far))
    return lane_map


@dataclass(frozen=True)
class _Mover:
    track_id: str
    category: int
    start_xy_m: tuple[float, float]
    velocity_mps: tuple[float, float]
    size_m: tuple[float, float]
    height_m: float


def _road_point(rng: np.random.Generator, spec: GridSpec, near_xy: np.ndarray, offset_m: float) -> tuple:
    """A point on a line parallel to a random road, ``offset_m`` to its side, near ``near_xy``.

    Returns:
        (x, y, axis, side): axis 0 for roads along x, 1 along y; side ±1.
    """
    axis = int(rng.integers(2))
    j = int(np.argmin(np.abs(np.arange(spec.intersections) * spec.spacing_m - near_xy[1 - axis])))
    if rng.random() < 0.3:  # sometimes a neighbouring road
        j = int(np.clip(j + rng.choice([-1, 1]), 0, spec.intersections - 1))
    side = int(rng.choice([-1, 1]))
    along = near_xy[axis] + rng.uniform(-SCENE_RADIUS_M, SCENE_RADIUS_M)
    # A sidewalk stops at the cross road: move points off the intersection onto the kerb beyond it.
    cross = np.arange(spec.intersections) * spec.spacing_m
    k = int(np.argmin(np.abs(cross - along)))
    if abs(along - cross[k]) < offset_m:
        along = cross[k] + np.copysign(offset_m, along - cross[k])
    across = j * spec.spacing_m + side * offset_m
    xy = (along, across) if axis == 0 else (across, along)
    return xy[0], xy[1], axis, side


def _movers(
    rng: np.random.Generator, spec: GridSpec, num_pedestrians: int, num_objects: int, ego_xy: np.ndarray
) -> list[_Mover]:
    movers: list[_Mover] = []
    for i in range(num_pedestrians):
        x, y, axis, side = _road_point(rng, spec, ego_xy, SIDEWALK_OFFSET_M)
        mode = rng.random()
        speed = rng.uniform(0.8, 1.6)
        if mode < 0.3:
            vel = (0.0, 0.0)
        elif mode < 0.7:  # along the sidewalk
            sign = rng.choice([-1.0, 1.0])
            vel = (sign * speed, 0.0) if axis == 0 else (0.0, sign * speed)
        else:  # towards and across the road
            vel = (0.0, -side * speed) if axis == 0 else (-side * speed, 0.0)
        movers.append(_Mover(f"ped-{i}", pb.PEDESTRIAN, (x, y), vel, PED_SIZE_M, 1.7))
    others = num_objects - num_pedestrians
    num_bikes = others // 10
    for i in range(others):
        bike = i < num_bikes
        offset = LANE_WIDTH_M - 0.7 if bike else LANE_WIDTH_M / 2
        x, y, axis, side = _road_point(rng, spec, ego_xy, offset)
        # Right-hand traffic: the -y side of an x road drives +x; the +x side of a y road drives +y.
        direction = -side if axis == 0 else side
        speed = rng.uniform(3.0, 7.0) if bike else (0.0 if rng.random() < 0.2 else rng.uniform(4.0, 13.0))
        vel = (direction * speed, 0.0) if axis == 0 else (0.0, direction * speed)
        if bike:
            movers.append(_Mover(f"bike-{i}", pb.BICYCLE, (x, y), vel, BIKE_SIZE_M, 1.7))
        else:
            movers.append(_Mover(f"veh-{i}", pb.VEHICLE, (x, y), vel, CAR_SIZE_M, 1.5))
    return movers


def _yaw(vel: tuple[float, float], rng: np.random.Generator) -> float:
    if vel == (0.0, 0.0):
        return float(rng.uniform(-np.pi, np.pi))
    return float(np.arctan2(vel[1], vel[0]))


def synthetic_scene(
    num_pedestrians: int,
    num_objects: int,
    num_frames: int,
    rate_hz: float = 10.0,
    seed: int = 0,
    spec: GridSpec | None = None,
    start_ns: int = 1_000_000_000,
    position_noise_m: float = 0.02,
) -> list[pb.TrackedObjects]:
    """Frames of one synthetic scene around an ego driving along a road of :func:`grid_lane_map`.

    Args:
        num_pedestrians: Pedestrians per frame (P); all are visible in every frame.
        num_objects: Objects per frame besides the ego (N >= P): the rest are vehicles, one in
            ten of them bicycles.
        num_frames: Frames to generate.
        rate_hz: Frame rate, Hz.
        seed: Random seed (same seed ⇒ identical frames).
        spec: Road grid (the default of :func:`grid_lane_map`).
        start_ns: Timestamp of the first frame, ns.
        position_noise_m: Standard deviation of the per-frame position noise, m.

    Returns:
        ``num_frames`` ``TrackedObjects``, ego track id ``"ego"``.
    """
    if not 0 <= num_pedestrians <= num_objects or num_frames < 1 or rate_hz <= 0:
        raise GraphsimInputError(
            f"need 0 <= num_pedestrians ({num_pedestrians}) <= num_objects ({num_objects}), "
            f"num_frames >= 1 ({num_frames}), rate_hz > 0 ({rate_hz})"
        )
    spec = spec or GridSpec()
    rng = np.random.default_rng(seed)
    road = int(rng.integers(spec.intersections))
    ego_start = np.array([rng.uniform(0, (spec.intersections - 1) * spec.spacing_m), road * spec.spacing_m - 1.75])
    ego_speed = rng.uniform(4.0, 10.0)
    movers = _movers(rng, spec, num_pedestrians, num_objects, ego_start)
    yaws = [_yaw(m.velocity_mps, rng) for m in movers]
    start = np.array([m.start_xy_m for m in movers]).reshape(-1, 2)
    vel = np.array([m.velocity_mps for m in movers]).reshape(-1, 2)
    period_s = 1.0 / rate_hz
    frames = []
    for f in range(num_frames):
        t_s = f * period_s
        xy = start + vel * t_s + rng.normal(0.0, position_noise_m, start.shape)
        msg = pb.TrackedObjects(timestamp_ns=start_ns + round(t_s * 1e9), frame_id="map")
        ex = ego_start[0] + ego_speed * t_s
        msg.ego.CopyFrom(
            pb.TrackedObject(
                track_id="ego",
                category=pb.VEHICLE,
                x=ex,
                y=ego_start[1],
                yaw=0.0,
                vx=ego_speed,
                vy=0.0,
                length=4.8,
                width=2.0,
                height=1.6,
            )
        )
        for m, (x, y), yaw in zip(movers, xy.tolist(), yaws, strict=True):
            msg.objects.add(
                track_id=m.track_id,
                category=m.category,
                x=x,
                y=y,
                yaw=yaw,
                vx=m.velocity_mps[0],
                vy=m.velocity_mps[1],
                length=m.size_m[0],
                width=m.size_m[1],
                height=m.height_m,
            )
        frames.append(msg)
    return frames


def write_scene_log(path: str | Path, lane_map: pb.LaneMap | None, frames: list[pb.TrackedObjects]) -> Path:
    """Write a map (stamped with the first frame's time; none if ``None``) and tracks frames as a graphsim log."""
    path = Path(path)
    with LogWriter(path) as writer:
        if lane_map is not None:
            writer.write_map(lane_map, frames[0].timestamp_ns if frames else 0)
        for msg in frames:
            writer.write_tracks(msg)
    return path
