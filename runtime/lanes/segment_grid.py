"""Centreline segments of a map and the uniform grids that find the nearest one exactly."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from graphsim.runtime.common.ragged import repeat_arange
from graphsim.runtime.lanes.geometry import (
    CHUNK_PAIRS,
    FAR_M,
    SLACK_M,
    grid_shape,
    pad_groups,
    seg_dist2,
    seg_dist2_xy,
)

# At most this many grid levels for the nearest-segment search (radii grow 4x per level).
MAX_GRID_LEVELS = 4


@dataclass(frozen=True)
class Segments:
    """All centreline segments of a map, lane by lane in traffic order, plus one far sentinel.

    Attributes:
        ax, ay: (S + 1,) segment start, m.
        ex, ey: (S + 1,) segment vector end - start, m.
        inv_len2: (S + 1,) 1 / squared length, 1/m² (0 for zero-length segments).
        len_m: (S + 1,) segment length, m.
        s0_m: (S + 1,) arc length of the segment start along its lane, m.
        lane: (S + 1,) lane index; -1 for the sentinel at index S.
        planes: (8, S + 1) ``ax, ay, ex, ey, inv_len2, s0_m, len_m`` and ``lane`` (as float, exact),
            so a query gathers all of them for its candidates in one call.
    """

    ax: np.ndarray
    ay: np.ndarray
    ex: np.ndarray
    ey: np.ndarray
    inv_len2: np.ndarray
    len_m: np.ndarray
    s0_m: np.ndarray
    lane: np.ndarray
    planes: np.ndarray = dataclasses.field(init=False, repr=False)

    def __post_init__(self) -> None:
        planes = [self.ax, self.ay, self.ex, self.ey, self.inv_len2, self.s0_m, self.len_m, self.lane.astype(float)]
        object.__setattr__(self, "planes", np.stack(planes))

    @property
    def count(self) -> int:
        """S, the number of real segments (the sentinel excluded)."""
        return self.lane.size - 1

    @classmethod
    def from_centerlines(cls, centerlines: Sequence[np.ndarray]) -> Segments:
        """Segments of each (n_i, 2) polyline, with the sentinel appended."""
        a = [c[:-1] for c in centerlines] + [np.full((1, 2), FAR_M)]
        b = [c[1:] for c in centerlines] + [np.full((1, 2), FAR_M)]
        a_m, e_m = np.concatenate(a), np.concatenate(b) - np.concatenate(a)
        len_m = np.hypot(e_m[:, 0], e_m[:, 1])
        len2 = len_m * len_m
        # Below 1e-300 m² (1/len² would overflow) a segment is a point: its distances change by < 1e-150 m.
        inv_len2 = np.divide(1.0, len2, out=np.zeros_like(len2), where=len2 > 1e-300)
        counts = np.array([c.shape[0] - 1 for c in centerlines] + [1], dtype=np.int64)
        lane = np.repeat(np.arange(counts.size, dtype=np.int64), counts)
        lane[-1] = -1
        cum = np.cumsum(len_m) - len_m  # arc length from the first lane's start
        first = np.cumsum(counts) - counts
        s0_m = cum - np.repeat(cum[first], counts)
        return cls(a_m[:, 0], a_m[:, 1], e_m[:, 0], e_m[:, 1], inv_len2, len_m, s0_m, lane)

    def dist2(self, qx: np.ndarray, qy: np.ndarray, seg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:func:`seg_dist2` from points (qx, qy) to the segments ``seg`` (broadcast)."""
        return seg_dist2(qx, qy, self.ax[seg], self.ay[seg], self.ex[seg], self.ey[seg], self.inv_len2[seg])

    def brute_nearest(self, xy_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest real segment (lowest index on ties) and its squared distance, by full search."""
        m, s = xy_m.shape[0], self.count
        best = np.empty(m, dtype=np.int64)
        best_d2 = np.empty(m, dtype=np.float64)
        step = max(1, CHUNK_PAIRS // max(s, 1))
        seg = np.arange(s)
        for i in range(0, m, step):
            q = xy_m[i : i + step]
            d2, _ = self.dist2(q[:, :1], q[:, 1:], seg[None, :])
            best[i : i + step] = np.argmin(d2, axis=1)
            best_d2[i : i + step] = d2[np.arange(q.shape[0]), best[i : i + step]]
        return best, best_d2


@dataclass(frozen=True)
class SegmentGrid:
    """Uniform grid: per cell, every segment within ``radius_m`` of any point of the cell.

    Attributes:
        cell_m: Cell side, m.
        nx, ny: Cell counts along x, y.
        radius_m: A candidate within this distance of a point in the cell is the true nearest.
        table: (rows, C) candidate segment ids ascending, padded with the sentinel id S.
        row_count: (rows,) candidates in each row of ``table``.
        framed_rows: ((nx + 2) * (ny + 2),) row of ``table`` per cell (cell id = ix * (ny + 2) + iy),
            the grid framed by a ring of empty cells (row 0), so a query looks up the cell its
            coordinates fall in without masking points outside.
        x_edges_m, y_edges_m: (nx + 1,), (ny + 1,) cell borders, m.
        seg_columns: (C, rows) ``table.T``: a query gathers (C, M) candidate ids, then their
            :attr:`Segments.planes` (small tables, which stay in cache).
    """

    cell_m: float
    nx: int
    ny: int
    radius_m: float
    table: np.ndarray
    row_count: np.ndarray
    framed_rows: np.ndarray = dataclasses.field(repr=False)
    x_edges_m: np.ndarray = dataclasses.field(repr=False)
    y_edges_m: np.ndarray = dataclasses.field(repr=False)
    seg_columns: np.ndarray = dataclasses.field(repr=False)

    @classmethod
    def of_table(
        cls,
        origin_m: tuple[float, float, float],
        shape: tuple[int, int],
        radius_m: float,
        rows: tuple[np.ndarray, np.ndarray, np.ndarray],
    ) -> SegmentGrid:
        """The grid of ``rows`` = (row of ``table`` per cell ix * ny + iy, table, row_count),
        ``origin_m`` = (x0, y0, cell side) with (x0, y0) the lower-left corner of cell (0, 0)."""
        (x0_m, y0_m, cell_m), (nx, ny) = origin_m, shape
        row_of_cell, table, row_count = rows
        framed = np.zeros((nx + 2, ny + 2), dtype=np.int64)
        framed[1:-1, 1:-1] = row_of_cell.reshape(nx, ny)
        ids = np.ascontiguousarray(table.T)  # C order: gathers along the last axis are fast
        x_edges, y_edges = x0_m + np.arange(nx + 1) * cell_m, y0_m + np.arange(ny + 1) * cell_m
        return cls(cell_m, nx, ny, radius_m, table, row_count, framed.ravel(), x_edges, y_edges, ids)

    @classmethod
    def build(cls, segs: Segments, cell_m: float, radius_m: float) -> SegmentGrid:
        s = segs.count
        ax, ay, ex, ey = segs.ax[:s], segs.ay[:s], segs.ex[:s], segs.ey[:s]
        if s == 0:
            empty = (np.zeros(1, np.int64), np.zeros((1, 1), np.int64), np.zeros(1, np.int64))
            return cls.of_table((0.0, 0.0, cell_m), (1, 1), radius_m, empty)
        lo = np.array([np.minimum(ax, ax + ex).min(), np.minimum(ay, ay + ey).min()]) - radius_m
        hi = np.array([np.maximum(ax, ax + ex).max(), np.maximum(ay, ay + ey).max()]) + radius_m
        cell_m, nx, ny = grid_shape(lo, hi, cell_m)
        # A point of a cell is within radius_m of a segment only if the cell centre is within
        # radius_m + half the diagonal: a superset, which keeps the candidate lists exact.
        reach = radius_m + cell_m * math.sqrt(0.5) + SLACK_M
        ix_lo = np.floor((np.minimum(ax, ax + ex) - reach - lo[0]) / cell_m).clip(0, nx - 1).astype(np.int64)
        ix_hi = np.floor((np.maximum(ax, ax + ex) + reach - lo[0]) / cell_m).clip(0, nx - 1).astype(np.int64)
        iy_lo = np.floor((np.minimum(ay, ay + ey) - reach - lo[1]) / cell_m).clip(0, ny - 1).astype(np.int64)
        iy_hi = np.floor((np.maximum(ay, ay + ey) + reach - lo[1]) / cell_m).clip(0, ny - 1).astype(np.int64)
        wx = ix_hi - ix_lo + 1
        seg, k = repeat_arange(wx * (iy_hi - iy_lo + 1))
        ix = ix_lo[seg] + k % wx[seg]
        iy = iy_lo[seg] + k // wx[seg]
        d2, _ = segs.dist2(lo[0] + (ix + 0.5) * cell_m, lo[1] + (iy + 0.5) * cell_m, seg)
        keep = d2 <= reach * reach
        row_of_cell, table, row_count = pad_groups(ix[keep] * ny + iy[keep], seg[keep], nx * ny, s)
        rows = (row_of_cell, table, row_count)
        return cls.of_table((float(lo[0]), float(lo[1]), cell_m), (nx, ny), radius_m, rows)

    def candidate_pairs(self, xy_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat (point, candidate segment) pairs of each point's cell, grouped by point, segments
        ascending within a point (none outside the grid).

        Flat rather than padded: cell lists vary from a few segments to hundreds at a big junction,
        and a padded (M, C) block would make every point pay for the most crowded cell.
        """
        row = self.rows(xy_m)
        point, k = repeat_arange(self.row_count[row])
        return point, self.table[row[point], k]

    def rows(self, xy_m: np.ndarray) -> np.ndarray:
        """(M,) row of ``table`` of each (M, 2) point's cell; 0 (no candidates) outside the grid.

        Cell indices shifted by one by a search among the cell borders (outside: the empty frame); a
        point within rounding of a border may land in the neighbouring cell, whose list the build's
        ``SLACK_M`` covers.
        """
        ix = self.x_edges_m.searchsorted(xy_m[:, 0], side="right")  # in [0, nx + 1]
        ix *= self.ny + 2
        ix += self.y_edges_m.searchsorted(xy_m[:, 1], side="right")
        return self.framed_rows.take(ix)


def grid_levels(segs: Segments, cell_m: float, radius_m: float) -> tuple[SegmentGrid, ...]:
    """Grid levels, each 4x coarser with a 4x larger exactness radius than the one before, up to
    the map's size; points beyond the last level's radius are searched by brute force."""
    n = segs.count
    xs = np.concatenate([segs.ax[:n], segs.ax[:n] + segs.ex[:n], [0.0]])
    ys = np.concatenate([segs.ay[:n], segs.ay[:n] + segs.ey[:n], [0.0]])
    diag_m = float(np.hypot(np.ptp(xs[:-1] if n else xs), np.ptp(ys[:-1] if n else ys)))
    grids = [SegmentGrid.build(segs, cell_m, radius_m)]
    while grids[-1].radius_m < diag_m and len(grids) < MAX_GRID_LEVELS:
        coarser = SegmentGrid.build(segs, grids[-1].cell_m * 4.0, grids[-1].radius_m * 4.0)
        if 2 * coarser.table.shape[1] > n:  # about as wide as a brute-force search: use that
            break
        grids.append(coarser)
    return tuple(grids)


def grid_nearest(segs: Segments, grid: SegmentGrid, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest candidate segment of each (M, 2) point in ``grid`` (lowest id on ties), its squared
    distance and the clamped projection parameter t on it; for points without candidates the
    sentinel, a squared distance beyond any radius (``inf`` or ~1e60) and any t."""
    m = q.shape[0]
    row = grid.rows(q)
    count = grid.row_count[row]
    width = max(int(count.max(initial=0)), 1)
    if m * width <= 2 * int(count.sum()):
        # Cells of similar size: one padded (C, M) block costs fewer calls than flat pairs. Rows
        # hold their segments ascending, then the sentinel, so argmin picks the lowest id on ties.
        cand = grid.seg_columns[:width].take(row, axis=1)
        cols = segs.planes[:5].take(cand, axis=1)
        d2c, tc = seg_dist2_xy(q.T[:, None, :], cols[:2], cols[2:4], cols[4])
        col = d2c.argmin(axis=0)
        col *= m
        col += np.arange(m)
        seg = cand.take(col)
        # a point without candidates gets the sentinel at ~1e60 m²: beyond every radius, as inf is
        return seg, d2c.take(col), tc.take(col)
    seg = np.full(m, segs.count, dtype=np.int64)
    best_d2 = np.full(m, np.inf)
    t = np.zeros(m)
    point, k = repeat_arange(count)  # grid.candidate_pairs(q), on the rows already looked up
    if point.size:
        cand = grid.table[row[point], k]
        d2c, tc = segs.dist2(q[point, 0], q[point, 1], cand)
        has = count > 0
        best_d2[has] = np.minimum.reduceat(d2c, (np.cumsum(count) - count)[has])
        hit = np.flatnonzero(d2c == best_d2[point])  # ascending: the first per point is the lowest id
        first = hit[np.concatenate([[True], point[hit[1:]] != point[hit[:-1]]])]
        seg[point[first]] = cand[first]
        t[point[first]] = tc[first]
    return seg, best_d2, t
