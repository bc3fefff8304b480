"""Distances to polygon outlines: the kerb (the drivable area's outline) and the crosswalks.

A map's drivable area is a union of abutting polygons (one per carriageway edge and per
junction), so the kerb is the outline of the union, not every polygon edge: a seam between an
edge's polygon and its junction's lies inside the road. :func:`union_outline` keeps the pieces of
the polygon edges that have the union on one side only, found with the existing even-odd
containment test (:class:`~graphsim.runtime.lanes.polygons.PolygonIndex`). :class:`OutlineDistance`
then answers nearest-outline distances through the centreline machinery
(:class:`~graphsim.runtime.lanes.segment_grid.SegmentGrid`, exact up to its radius);
:func:`outline_distance_reference_m` is the readable brute-force version it is tested against.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.lanes.geometry import as_points
from graphsim.runtime.lanes.polygons import PolygonIndex
from graphsim.runtime.lanes.segment_grid import SegmentGrid, Segments, grid_nearest

# Polygon edges are cut into pieces at most this long before the one-side test, m: the outline's
# ends are placed to within half of it.
OUTLINE_PIECE_M = 0.25
# The one-side test probes this far either side of a piece's midpoint, m: seams narrower than
# this (rounding gaps between abutting polygons) count as inside the union.
OUTLINE_PROBE_M = 0.05


def polygon_edges(polygons: Sequence[np.ndarray]) -> np.ndarray:
    """(E, 2, 2) [start, end] of every edge of the rings (each closed by its last-to-first edge), m."""
    if not polygons:
        return np.zeros((0, 2, 2))
    return np.concatenate([np.stack([ring, np.roll(ring, -1, axis=0)], axis=1) for ring in polygons])


def union_outline(
    index: PolygonIndex, piece_m: float = OUTLINE_PIECE_M, probe_m: float = OUTLINE_PROBE_M
) -> np.ndarray:
    """(K, 2, 2) segments of the outline of the union of ``index``'s polygons, m.

    Every edge is cut into equal pieces of at most ``piece_m``; a piece is kept when exactly one of
    the two points ``probe_m`` either side of its midpoint (along the edge's normal) lies inside the
    union. Kept pieces that follow each other on one edge are merged back into one segment.
    """
    if not (piece_m > 0 and probe_m > 0):
        raise GraphsimInputError(f"piece_m and probe_m must be > 0, got {piece_m}, {probe_m}")
    edges = polygon_edges(index.polygons)
    if edges.shape[0] == 0:
        return np.zeros((0, 2, 2))
    vec = edges[:, 1] - edges[:, 0]
    length = np.hypot(vec[:, 0], vec[:, 1])
    edges, vec, length = edges[length > 0], vec[length > 0], length[length > 0]
    pieces = np.maximum(np.ceil(length / piece_m).astype(np.int64), 1)
    edge = np.repeat(np.arange(edges.shape[0]), pieces)
    k = np.arange(edge.size) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    t0 = k / pieces[edge]
    t1 = (k + 1) / pieces[edge]
    mid = edges[edge, 0] + ((t0 + t1) / 2)[:, None] * vec[edge]
    normal = np.stack([-vec[:, 1], vec[:, 0]], axis=1) / length[:, None]
    inside = index.contains(np.concatenate([mid + probe_m * normal[edge], mid - probe_m * normal[edge]]))
    keep = inside[: edge.size] != inside[edge.size :]
    # merge runs of kept pieces of one edge: a run starts where the previous piece is not kept or
    # belongs to another edge
    prev_same = np.concatenate([[False], (edge[1:] == edge[:-1]) & keep[:-1]])
    starts = np.flatnonzero(keep & ~prev_same)
    next_same = np.concatenate([(edge[1:] == edge[:-1]) & keep[1:], [False]])
    ends = np.flatnonzero(keep & ~next_same)
    a = edges[edge[starts], 0] + t0[starts, None] * vec[edge[starts]]
    b = edges[edge[ends], 0] + t1[ends, None] * vec[edge[ends]]
    return np.stack([a, b], axis=1)


class OutlineDistance:
    """Distance from points to the nearest of a fixed set of segments, exact up to ``radius_m``.

    Args:
        segments_m: (K, 2, 2) [start, end] segments, m (K may be 0: every distance is ``inf``).
        radius_m: Distances up to this are exact; beyond it the answer is ``inf``.
        cell_m: Side of the grid cells, m.
    """

    def __init__(self, segments_m: np.ndarray, radius_m: float, cell_m: float = 10.0) -> None:
        seg = np.asarray(segments_m, dtype=np.float64).reshape(-1, 2, 2)
        if not (np.isfinite(radius_m) and radius_m > 0):
            raise GraphsimInputError(f"radius_m must be finite and > 0, got {radius_m}")
        self.radius_m = float(radius_m)
        self.count = seg.shape[0]
        self._segs = Segments.from_centerlines(list(seg))
        self._grid = SegmentGrid.build(self._segs, cell_m, self.radius_m) if self.count else None

    def distance_m(self, xy_m: np.ndarray, check: bool = True) -> np.ndarray:
        """(M, 2) points, m -> (M,) float64 distance to the nearest segment, m; ``inf`` beyond ``radius_m``."""
        q = as_points(xy_m, "xy_m", "(M, 2)") if check else xy_m
        if self._grid is None or q.shape[0] == 0:
            return np.full(q.shape[0], np.inf)
        _, d2, _ = grid_nearest(self._segs, self._grid, q)
        dist = np.sqrt(d2)
        return np.where(dist <= self.radius_m, dist, np.inf)


def outline_distance_reference_m(xy_m: np.ndarray, segments_m: np.ndarray) -> np.ndarray:
    """Readable reference of :meth:`OutlineDistance.distance_m` without the radius: (M,) float64, m.

    For each point, the distance to each segment's closest point (the projection clamped to the
    segment), minimised over the segments; ``inf`` without segments.
    """
    out = np.full(len(xy_m), np.inf)
    for i, p in enumerate(np.asarray(xy_m, dtype=np.float64)):
        for a, b in np.asarray(segments_m, dtype=np.float64).reshape(-1, 2, 2):
            e = b - a
            len2 = float(e @ e)
            t = 0.0 if len2 == 0 else min(max(float((p - a) @ e) / len2, 0.0), 1.0)
            out[i] = min(out[i], float(np.hypot(*(p - (a + t * e)))))
    return out
