"""Degenerate lane-map geometry: found, dropped and counted, so one bad element never refuses a map.

Real maps (SUMO networks imported from OpenStreetMap, converters, other tools) carry elements
that describe no area or no path: a dead-end junction's two-point outline, a polygon whose
vertices are collinear, a lane with a single point. :func:`drop_degenerate` removes them (and
every successor / predecessor reference to a removed lane) and counts them in a
:class:`DroppedGeometry`; ``LaneIndex.from_proto`` calls it and warns once per map. A lane of
two or more coinciding points is kept: the lane index treats it as a point (a zero-length
lane), as it always has (``graphsim sim``'s map export drops such lanes). A
non-finite coordinate is not degenerate geometry but a broken map: it is refused, naming the
field. Self-intersecting polygons are kept: the even-odd rule of the polygon index defines their
inside (``graphsim sim``'s map export repairs them before they are written).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.proto import pb

# a polygon whose points all lie within this distance of one line covers nothing a road user stands on
MIN_POLYGON_WIDTH_M = 1e-6


@dataclass(frozen=True)
class DroppedGeometry:
    """What :func:`drop_degenerate` removed from one map.

    Attributes:
        lanes: Lanes whose centreline has fewer than 2 points.
        drivable_areas: Drivable-area polygons with fewer than 3 distinct points or zero area.
        crosswalks: Crosswalk polygons likewise.
        example: One removed element and why, for the warning ("" when none).
    """

    lanes: int = 0
    drivable_areas: int = 0
    crosswalks: int = 0
    example: str = ""

    def __post_init__(self) -> None:
        if min(self.lanes, self.drivable_areas, self.crosswalks) < 0:
            raise GraphsimInputError(f"dropped-geometry counts must be >= 0, got {self}")

    @property
    def total(self) -> int:
        """All removed elements."""
        return self.lanes + self.drivable_areas + self.crosswalks

    def as_counts(self) -> dict[str, int]:
        """``{"lanes": n, "drivable_areas": n, "crosswalks": n}``."""
        return {"lanes": self.lanes, "drivable_areas": self.drivable_areas, "crosswalks": self.crosswalks}

    def message(self) -> str:
        """The one warning of a map with degenerate elements."""
        return (
            f"lane map: dropped {self.total} degenerate element(s) ({self.lanes} lanes, {self.drivable_areas} "
            f"drivable areas, {self.crosswalks} crosswalks), e.g. {self.example}"
        )


def _array(points: Sequence[pb.Point2], where: str) -> np.ndarray:
    """(n, 2) float64 of a point list; a non-finite coordinate raises, naming the point."""
    arr = np.array([(p.x, p.y) for p in points], dtype=np.float64).reshape(-1, 2)
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if bad.size:
        raise GraphsimInputError(f"{where}[{bad[0]}] has non-finite coordinates {tuple(arr[bad[0]])}")
    return arr


def distinct_points(points_m: np.ndarray, closed: bool = False) -> np.ndarray:
    """(k, 2) ``points_m`` ((n, 2)) without consecutive repeats (and, ``closed``, a closing repeat of the first)."""
    if len(points_m) == 0:
        return points_m
    keep = np.ones(len(points_m), dtype=bool)
    keep[1:] = np.any(np.diff(points_m, axis=0) != 0.0, axis=1)
    out = points_m[keep]
    if closed and len(out) > 1 and np.array_equal(out[0], out[-1]):
        out = out[:-1]
    return out


def collinear(points_m: np.ndarray) -> bool:
    """Whether (n, 2) points lie on one line (within :data:`MIN_POLYGON_WIDTH_M`): a ring of them covers nothing."""
    centred = points_m - points_m.mean(axis=0)
    return float(np.linalg.svd(centred, compute_uv=False)[-1]) < MIN_POLYGON_WIDTH_M * math.sqrt(len(points_m))


def polygon_defect(ring_m: np.ndarray) -> str | None:
    """Why an (n, 2) ring is degenerate (fewer than 3 distinct points; zero area: all points on one line), or
    ``None``. A self-intersecting ring is not degenerate (e.g. a bow-tie, whose signed area may be 0)."""
    ring = distinct_points(ring_m, closed=True)
    distinct = len(np.unique(ring, axis=0))
    if distinct < 3:
        return f"{distinct} distinct points, needs >= 3"
    if collinear(ring):
        return "zero area"
    return None


def lane_defect(line_m: np.ndarray) -> str | None:
    """Why an (n, 2) centreline is degenerate (fewer than 2 distinct points: zero length), or ``None``."""
    if len(distinct_points(line_m)) < 2:
        return f"{len(distinct_points(line_m))} distinct points, zero length"
    return None


def drop_degenerate(lane_map: pb.LaneMap) -> tuple[pb.LaneMap, DroppedGeometry]:
    """``lane_map`` without its degenerate elements, and what was dropped.

    Returns the input object itself when nothing is degenerate (no copy).

    Raises:
        GraphsimInputError: A non-finite coordinate, naming the element and field.
    """
    bad_lanes: set[int] = set()
    example = ""
    for i, lane in enumerate(lane_map.lanes):
        where = f"lane '{lane.id}' (lanes[{i}]) field 'centerline'"
        if len(_array(lane.centerline, where)) < 2:
            bad_lanes.add(i)
            example = example or f"{where}: {len(lane.centerline)} points, needs >= 2"
    bad_polygons: dict[str, set[int]] = {"drivable_areas": set(), "crosswalks": set()}
    for name, bad in bad_polygons.items():
        for i, poly in enumerate(getattr(lane_map, name)):
            where = f"lane_map.{name}[{i}] (id '{poly.id}') field 'points'"
            ring = _array(poly.points, where)
            defect = polygon_defect(ring) if len(ring) else "no points"
            if defect is not None:
                bad.add(i)
                example = example or f"{where}: {defect}"
    dropped = DroppedGeometry(len(bad_lanes), len(bad_polygons["drivable_areas"]), len(bad_polygons["crosswalks"]),
                              example)  # fmt: skip
    if not dropped.total:
        return lane_map, dropped
    gone = {lane_map.lanes[i].id for i in bad_lanes}
    out = pb.LaneMap()
    out.CopyFrom(lane_map)
    del out.lanes[:]
    for i, lane in enumerate(lane_map.lanes):
        if i in bad_lanes:
            continue
        kept = out.lanes.add()
        kept.CopyFrom(lane)
        del kept.successors[:]
        del kept.predecessors[:]
        kept.successors.extend(r for r in lane.successors if r not in gone)
        kept.predecessors.extend(r for r in lane.predecessors if r not in gone)
    for name, bad in bad_polygons.items():
        field = getattr(out, name)
        del field[:]
        field.extend(p for i, p in enumerate(getattr(lane_map, name)) if i not in bad)
    return out, dropped
