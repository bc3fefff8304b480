"""Filling a ``graphsim.v1.LaneMap`` from arrays: the one way both map converters add lanes and polygons."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from graphsim.runtime.proto import pb


def add_lane(
    lane_map: pb.LaneMap,
    lane_id: str,
    centerline_xy_m: np.ndarray,
    width_m: float,
    successors: Iterable[str],
    predecessors: Iterable[str],
) -> None:
    """Append a lane: (K, 2) centreline in the direction of traffic, m, its width and its links."""
    lane = lane_map.lanes.add(id=lane_id, width=width_m)
    for x, y in centerline_xy_m:
        lane.centerline.add(x=float(x), y=float(y))
    lane.successors.extend(successors)
    lane.predecessors.extend(predecessors)


def add_polygon(container: Any, polygon_id: str, ring_xy_m: np.ndarray) -> None:
    """Append a polygon of the (K, 2) exterior ring, m (not closed), to a repeated Polygon field."""
    poly = container.add(id=polygon_id)
    for x, y in ring_xy_m:
        poly.points.add(x=float(x), y=float(y))
