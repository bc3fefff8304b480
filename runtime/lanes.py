"""Lane-map geometry for Graph-SIM's relative-importance matrix B (Section III-E, NOTES item 8).

B[0, i] needs "the distance along the road closest to the pedestrian, in the direction of
traffic" and whether object i stands on the drivable area. :class:`LaneIndex` answers the four
queries this takes, on batched arrays, with every index built once per map:

* :meth:`LaneIndex.nearest_lane`: nearest lane centreline (Euclidean distance to its polyline).
  A uniform grid lists, per cell, every segment within ``cell diagonal / 2 + search_radius_m``
  of the cell centre, so a candidate found within ``search_radius_m`` is provably the nearest.
  Points with no such candidate (far from every lane, or outside the grid) go to coarser grid
  levels (4x the cell and the radius each) and finally to a brute-force search over all
  segments. Results are exact either way. :meth:`LaneIndex.nearest_lane_and_arc_m` adds each
  point's arc length on that lane, through one grid exact up to the queried distance.
* :meth:`LaneIndex.along_lane_m`: signed arc length along a lane's *corridor* (the lane plus its
  predecessor / successor chains), cached per lane and ``reach_m``;
  :meth:`LaneIndex.corridor_arcs_m` gives the query arcs of flat (lane, point) pairs.
* :meth:`LaneIndex.is_drivable` and :meth:`LaneIndex.in_crosswalk`: even-odd point-in-polygon
  tests through :class:`PolygonIndex`, whose horizontal bands list the edges a ray from a point
  can cross; :meth:`PolygonIndex.contains` splits the bands into cells that hold a constant parity
  and the few edges whose crossings a point in them must still test (per-polygon parities as the
  bits of one integer). :func:`point_in_polygons` is the same test for callers with bare vertex
  arrays.

Ties (a point equally far from two segments) go to the lowest segment index: lanes in map
order, segments in traffic order; in a corridor, the reference lane first, then lanes in map
order. Queries are a fixed handful of numpy operations on candidate arrays (for the grid a padded
block where the queried cells hold similar numbers of candidates, else flat point-segment pairs;
padded blocks for corridors and polygon cells), laid out (candidates, points) so that x and y
go through each operation together and reductions run over the short axis; Python loops run
only while building an index (and, in :meth:`LaneIndex.nearest_lane`, over at most four grid
levels, in :meth:`LaneIndex.corridor_arcs_m` over at most four corridor columns). Per-call
overhead dominates at runtime sizes, so the hot paths avoid numpy's Python wrappers (``a.take``
rather than ``np.take``), keep their gather tables small and, with ``check=False``, skip input
checks their caller has made; inside a full preprocessing pass, freshly allocated memory is slow
to touch, so the largest temporaries are allocated once per query and reused.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from graphsim.runtime.errors import GraphsimInputError
from graphsim.runtime.mapgeometry import DroppedGeometry, drop_degenerate
from graphsim.runtime.proto import pb
from graphsim.runtime.ragged import repeat_arange

# Padding entries point at a sentinel segment / edge this far away: finite, so no inf - inf = nan
# reaches an argmin, and its squared distance (~1e60) stays far below float64 overflow.
_FAR_M = 1e30
# Candidate lists are built with this much slack so that rounding in the cell lookup of a query
# point (~1e-12 m at city-scale coordinates) can never drop a segment or edge it needs.
_SLACK_M = 1e-6
# Grids are coarsened to at most this many cells (a stray far-away vertex must not allocate GBs).
_MAX_CELLS = 1 << 22
# At most this many grid levels for the nearest-segment search (radii grow 4x per level).
_MAX_GRID_LEVELS = 4
# Grids with at most this many candidates per cell are queried as one full-width padded block.
_PADDED_MAX_WIDTH = 32
# At most this many rows (distinct edge end y values) and cells in a polygon index's cell table.
_MAX_CELL_ROWS = 1 << 10
_MAX_POLYGON_CELLS = 1 << 16
# Padded tables at most this wide are gathered whole: cutting them to the rows in use costs more.
_PADDED_MIN_WIDTH = 4
# Brute-force fallbacks work in chunks of about this many point-segment pairs.
_CHUNK_PAIRS = 1 << 20


def _as_points(xy_m: np.ndarray, name: str, shape: str) -> np.ndarray:
    """Validate a finite point array of the given ``shape`` text, e.g. ``"(M, 2)"``; returns float64."""
    arr = np.asarray(xy_m, dtype=np.float64)
    if arr.ndim != shape.count(",") + 1 or arr.shape[-1] != 2:
        raise GraphsimInputError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise GraphsimInputError(f"{name} contains non-finite coordinates")
    return arr


def _ring_array(points: Sequence[pb.Point2], where: str, min_points: int) -> np.ndarray:
    """(n, 2) float64 vertices of a protobuf point list, validated for count and finiteness."""
    if len(points) < min_points:
        raise GraphsimInputError(f"{where}: has {len(points)} points, needs >= {min_points}")
    arr = np.array([(p.x, p.y) for p in points], dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if bad.size:
        raise GraphsimInputError(f"{where}[{bad[0]}] has non-finite coordinates {tuple(arr[bad[0]])}")
    return arr


def _seg_dist2(
    qx: np.ndarray,
    qy: np.ndarray,
    ax: np.ndarray,
    ay: np.ndarray,
    ex: np.ndarray,
    ey: np.ndarray,
    inv_len2: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Squared distance from points to segments a + t·e, t ∈ [0, 1], and the clamped t.

    All arguments broadcast against each other. ``inv_len2`` is 1 / |e|² (0 for a zero-length
    segment, which then behaves as the point a). Every code path uses this arithmetic (this
    function or :func:`_seg_dist2_xy`, the same operations in the same order), so the grid and
    brute-force searches compute bit-identical distances and agree on ties.
    """
    dx = qx - ax
    dy = qy - ay
    # in place, one scratch array: fewer temporaries, the same operations in the same order
    t = dx * ex
    tmp = np.multiply(dy, ey)
    t += tmp
    t *= inv_len2
    # the method, not np.clip's wrapper, in one call (t is finite; a zero t keeps its sign, which
    # maximum / minimum may not: t enters results as t * e, to which dx is immune, and as s0 + t * len
    # with s0 never -0, the arc tables being differences and sums with +0 segment starts)
    t.clip(0.0, 1.0, out=t)
    np.multiply(t, ex, out=tmp)
    dx -= tmp
    np.multiply(t, ey, out=tmp)
    dy -= tmp
    dx *= dx
    dy *= dy
    dx += dy
    return dx, t


def _seg_dist2_xy(q: np.ndarray, a: np.ndarray, e: np.ndarray, inv_len2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_seg_dist2` on stacked planes: ``q``, ``a``, ``e`` (2, ...) hold x then y.

    The same operations on every element in the same order, so bit-identical to it, in 9 numpy
    calls rather than 15 (each pair of x and y operations is one call on the stacked planes).
    """
    d = q - a  # dx, dy
    prod = d * e
    t = prod[0] + prod[1]  # dx * ex + dy * ey
    t *= inv_len2
    t.clip(0.0, 1.0, out=t)
    np.multiply(t, e, out=prod)
    d -= prod
    d *= d
    return d[0] + d[1], t


def _grid_shape(lo: np.ndarray, hi: np.ndarray, cell_m: float) -> tuple[float, int, int]:
    """Cell size (coarsened to at most ``_MAX_CELLS`` cells) and cell counts covering [lo, hi]."""
    extent = np.maximum(hi - lo, 0.0)
    cell_m = max(cell_m, math.sqrt(float(extent[0] * extent[1]) / _MAX_CELLS), float(extent.max()) / _MAX_CELLS)
    nx, ny = (int(e // cell_m) + 1 for e in extent)
    return cell_m, nx, ny


def _pad_groups(
    group: np.ndarray, member: np.ndarray, num_groups: int, pad: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Padded member table of non-empty groups, members ascending.

    Returns ``row_of`` (num_groups,) int64, the table row of each group (0 = the all-padding row
    shared by empty groups), ``table`` (rows, width) int64 padded with ``pad``, and ``row_count``
    (rows,) int64, the members in each row.
    """
    order = np.lexsort((member, group))
    group, member = group[order], member[order]
    counts = np.bincount(group, minlength=num_groups)
    nonempty = counts > 0
    row_of = np.zeros(num_groups, dtype=np.int64)
    row_of[nonempty] = np.arange(1, int(nonempty.sum()) + 1)
    table = np.full((int(nonempty.sum()) + 1, max(int(counts.max(initial=0)), 1)), pad, dtype=np.int64)
    start = np.cumsum(counts) - counts
    table[row_of[group], np.arange(group.size) - start[group]] = member
    return row_of, table, np.concatenate([[0], counts[nonempty]])


def _gather_rows(table: np.ndarray, row_count: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``table[rows]`` cut to the widest of those rows (>= 1 column), so one crowded row elsewhere
    in the map (a big junction) does not widen every query."""
    width = max(int(row_count[rows].max(initial=0)), 1)
    return table[:, :width][rows]


@dataclass(frozen=True)
class _Segments:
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
    def from_centerlines(cls, centerlines: Sequence[np.ndarray]) -> _Segments:
        """Segments of each (n_i, 2) polyline, with the sentinel appended."""
        a = [c[:-1] for c in centerlines] + [np.full((1, 2), _FAR_M)]
        b = [c[1:] for c in centerlines] + [np.full((1, 2), _FAR_M)]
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
        """:func:`_seg_dist2` from points (qx, qy) to the segments ``seg`` (broadcast)."""
        return _seg_dist2(qx, qy, self.ax[seg], self.ay[seg], self.ex[seg], self.ey[seg], self.inv_len2[seg])

    def brute_nearest(self, xy_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest real segment (lowest index on ties) and its squared distance, by full search."""
        m, s = xy_m.shape[0], self.count
        best = np.empty(m, dtype=np.int64)
        best_d2 = np.empty(m, dtype=np.float64)
        step = max(1, _CHUNK_PAIRS // max(s, 1))
        seg = np.arange(s)
        for i in range(0, m, step):
            q = xy_m[i : i + step]
            d2, _ = self.dist2(q[:, :1], q[:, 1:], seg[None, :])
            best[i : i + step] = np.argmin(d2, axis=1)
            best_d2[i : i + step] = d2[np.arange(q.shape[0]), best[i : i + step]]
        return best, best_d2


@dataclass(frozen=True)
class _SegmentGrid:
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
            :attr:`_Segments.planes` (small tables, which stay in cache).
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
    ) -> _SegmentGrid:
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
    def build(cls, segs: _Segments, cell_m: float, radius_m: float) -> _SegmentGrid:
        s = segs.count
        ax, ay, ex, ey = segs.ax[:s], segs.ay[:s], segs.ex[:s], segs.ey[:s]
        if s == 0:
            empty = (np.zeros(1, np.int64), np.zeros((1, 1), np.int64), np.zeros(1, np.int64))
            return cls.of_table((0.0, 0.0, cell_m), (1, 1), radius_m, empty)
        lo = np.array([np.minimum(ax, ax + ex).min(), np.minimum(ay, ay + ey).min()]) - radius_m
        hi = np.array([np.maximum(ax, ax + ex).max(), np.maximum(ay, ay + ey).max()]) + radius_m
        cell_m, nx, ny = _grid_shape(lo, hi, cell_m)
        # A point of a cell is within radius_m of a segment only if the cell centre is within
        # radius_m + half the diagonal: a superset, which keeps the candidate lists exact.
        reach = radius_m + cell_m * math.sqrt(0.5) + _SLACK_M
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
        row_of_cell, table, row_count = _pad_groups(ix[keep] * ny + iy[keep], seg[keep], nx * ny, s)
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
        ``_SLACK_M`` covers.
        """
        ix = self.x_edges_m.searchsorted(xy_m[:, 0], side="right")  # in [0, nx + 1]
        ix *= self.ny + 2
        ix += self.y_edges_m.searchsorted(xy_m[:, 1], side="right")
        return self.framed_rows.take(ix)


class PolygonIndex:
    """Even-odd point-in-polygon tests against many polygons, built once.

    Each polygon is an exterior ring (not closed; concave and self-intersecting rings follow
    the even-odd rule); a point is inside a set of polygons if it is inside any of them (union,
    so overlapping polygons do not cancel). A point inside a polygon has an odd number of edge
    crossings on the ray towards +x; only edges whose half-open y-range [y_min, y_max) contains
    the point's y can cross, and horizontal bands of the plane list exactly those edges, so a
    query gathers a padded (M, C) candidate block and counts crossings per polygon. Points on
    an edge may fall either side.

    Args:
        polygons: (n_i, 2) vertex arrays, m, n_i >= 3.
        ids: Polygon ids for messages and :attr:`ids` ("" if unnamed); default the indices.
        band_m: Height of the index bands, m.
        where: Names the polygons in error messages, e.g. ``"lane_map.crosswalks"``.

    Raises:
        GraphsimInputError: A polygon with fewer than 3 vertices or non-finite coordinates.
    """

    def __init__(
        self,
        polygons: Sequence[np.ndarray],
        ids: Sequence[str] | None = None,
        band_m: float = 10.0,
        where: str = "polygons",
    ) -> None:
        if not band_m > 0 or not math.isfinite(band_m):
            raise GraphsimInputError(f"band_m must be finite and > 0, got {band_m}")
        ids = tuple(str(i) for i in range(len(polygons))) if ids is None else tuple(ids)
        if len(ids) != len(polygons):
            raise GraphsimInputError(f"{where}: {len(ids)} ids for {len(polygons)} polygons")
        rings = []
        for i, poly in enumerate(polygons):
            ring = np.array(poly, dtype=np.float64)  # a private copy: the index must not change under us
            name = f"{where}[{i}] (id '{ids[i]}')"
            if ring.ndim != 2 or ring.shape[1] != 2 or ring.shape[0] < 3:
                raise GraphsimInputError(f"{name}: needs an (n >= 3, 2) vertex array, got shape {ring.shape}")
            if not np.isfinite(ring).all():
                raise GraphsimInputError(f"{name}: vertices have non-finite coordinates")
            ring.flags.writeable = False
            rings.append(ring)
        self.ids: tuple[str, ...] = ids
        self.polygons: tuple[np.ndarray, ...] = tuple(rings)
        self._build(band_m)

    @classmethod
    def from_proto(cls, polygons: Sequence[pb.Polygon], where: str, band_m: float = 10.0) -> PolygonIndex:
        """Index protobuf polygons; ``where`` (e.g. ``"lane_map.drivable_areas"``) names them in errors."""
        rings = [_ring_array(p.points, f"{where}[{i}] (id '{p.id}') field 'points'", 3) for i, p in enumerate(polygons)]
        return cls(rings, [p.id for p in polygons], band_m, where)

    @property
    def num_polygons(self) -> int:
        """Number of polygons."""
        return len(self.polygons)

    def _build(self, band_m: float) -> None:
        nxt = [np.roll(r, -1, axis=0) for r in self.polygons]
        p1 = np.concatenate([*self.polygons, np.zeros((0, 2))])
        p2 = np.concatenate([*nxt, np.zeros((0, 2))])
        poly = np.repeat(np.arange(self.num_polygons, dtype=np.int64), [r.shape[0] for r in self.polygons])
        sloped = p1[:, 1] != p2[:, 1]  # horizontal edges never cross a horizontal ray
        p1, p2, poly = p1[sloped], p2[sloped], poly[sloped]
        e = poly.size
        # Edge arrays with a sentinel at index e whose y-range holds no finite query point.
        self._x1 = np.append(p1[:, 0], 0.0)
        self._y1 = np.append(p1[:, 1], _FAR_M)
        self._y2 = np.append(p2[:, 1], _FAR_M)
        self._dx = np.append(p2[:, 0] - p1[:, 0], 0.0)
        self._dy = np.append(p2[:, 1] - p1[:, 1], 1.0)
        self._poly = np.append(poly, 0)
        y_lo, y_hi = np.minimum(p1[:, 1], p2[:, 1]), np.maximum(p1[:, 1], p2[:, 1])
        self._y0_m = float(y_lo.min()) if e else 0.0
        extent = float(y_hi.max()) - self._y0_m if e else 0.0
        self._band_m = max(band_m, extent / _MAX_CELLS)
        self._num_bands = int(extent // self._band_m) + 1
        b_lo = np.floor((y_lo - _SLACK_M - self._y0_m) / self._band_m).clip(0, self._num_bands - 1).astype(np.int64)
        b_hi = np.floor((y_hi + _SLACK_M - self._y0_m) / self._band_m).clip(0, self._num_bands - 1).astype(np.int64)
        edge, k = repeat_arange(b_hi - b_lo + 1)
        self._row_of_band, self._table, self._row_count = _pad_groups(b_lo[edge] + k, edge, self._num_bands, e)
        self._build_cells(p1, p2, poly, band_m)

    def _build_cells(self, p1: np.ndarray, p2: np.ndarray, poly: np.ndarray, cell_m: float) -> None:
        """The cell index of :meth:`contains` (<= 64 polygons; ``_cell_row`` None beyond).

        Rows split the plane at every edge's end y (uniform bands where there are too many ends),
        columns are uniform, both framed by an unbounded cell on either side. Per cell, an edge's
        crossing on a ray from a point in it is decided if the edge spans the row and lies wholly
        left or right of the column (the computed crossing x lies within rounding of the edge's x
        range, which ``slack`` exceeds): its polygon bit then toggles a constant ``_cell_base``
        parity, or nothing. The other edges meeting the cell (few, where the edges are spread out)
        are tested per point with :meth:`mask`'s arithmetic, so the parities are bit-identical.
        """
        self._cell_row = None
        if self.num_polygons > 64:
            return
        e = poly.size
        bits_dtype = np.dtype(f"uint{max(8, 1 << math.ceil(math.log2(max(self.num_polygons, 1))))}")
        bit = np.left_shift(1, poly).astype(bits_dtype)
        x_lo, x_hi = np.minimum(p1[:, 0], p2[:, 0]), np.maximum(p1[:, 0], p2[:, 0])
        y_lo, y_hi = np.minimum(p1[:, 1], p2[:, 1]), np.maximum(p1[:, 1], p2[:, 1])
        scale = float(np.abs(np.concatenate([p1, p2, np.zeros((1, 2))])).max())
        slack = _SLACK_M + 1e-12 * scale
        y_edges = np.unique(np.concatenate([y_lo, y_hi]))
        # rows split at every end: each edge meeting a row spans it, so its point tests need no
        # straddle check (and (py - y1) / dy lies in [0, 1]: nothing can overflow)
        self._cell_rows_split = y_edges.size <= _MAX_CELL_ROWS
        if not self._cell_rows_split:  # uniform bands, at most _MAX_CELL_ROWS
            y_extent = float(y_hi.max()) - self._y0_m
            band_m = max(cell_m, y_extent / max(_MAX_CELL_ROWS, 1))
            y_edges = self._y0_m + np.arange(int(y_extent // band_m) + 2) * band_m
        x0 = float(x_lo.min()) - 2 * slack if e else 0.0
        x_extent = float(x_hi.max()) + 2 * slack - x0 if e else 0.0
        cell_m = max(cell_m, x_extent * (y_edges.size + 1) / _MAX_POLYGON_CELLS)
        x_edges = x0 + np.arange(int(x_extent // cell_m) + 2) * cell_m
        # framed: cell (c, r) spans [x_below[c], x_above[c]) x [y_below[r], y_above[r])
        x_below, x_above = np.append(-np.inf, x_edges), np.append(x_edges, np.inf)
        y_below, y_above = np.append(-np.inf, y_edges), np.append(y_edges, np.inf)
        rows, cols = y_below.size, x_below.size
        # (edge, row) pairs of the rows each edge meets, and whether it spans the row
        first = y_above.searchsorted(y_lo, side="right")
        edge, k = repeat_arange(y_below.searchsorted(y_hi, side="left") - first)
        row = first[edge] + k
        spans = (y_lo[edge] <= y_below[row]) & (y_above[row] <= y_hi[edge])
        # columns wholly left of the edge (crossings certain where it spans the row), then those
        # not wholly right of it (crossings possible)
        left_of = x_above.searchsorted(x_lo[edge] - slack, side="right")
        not_right = x_below.searchsorted(x_hi[edge] + slack, side="left")
        toggles = np.zeros((rows, cols), dtype=bits_dtype)
        certain = spans & (left_of > 0)
        np.bitwise_xor.at(toggles, (row[certain], left_of[certain] - 1), bit[edge[certain]])
        # a cell's constant parity: the toggles of the edges certainly right of it in its row
        base = np.bitwise_xor.accumulate(toggles[:, ::-1], axis=1)[:, ::-1]
        start = np.where(spans, left_of, 0)
        pair, k = repeat_arange(not_right - start)
        cell = (start[pair] + k) * rows + row[pair]
        row_of_cell, table, _ = _pad_groups(cell, edge[pair], rows * cols, e)
        table, row_of_table = np.unique(table, axis=0, return_inverse=True)  # cells sharing a list share a row
        self._cell_row = row_of_table.reshape(-1)[row_of_cell]
        self._cell_base = np.ascontiguousarray(base.T).reshape(-1)  # cell c * rows + r
        self._cell_x_m, self._cell_y_m, self._cell_rows = x_edges, y_edges, rows
        cand = np.ascontiguousarray(table.T)  # (C, rows of the table)
        self._cell_planes = np.stack([self._x1[cand], self._y1[cand], self._y2[cand], self._dx[cand], self._dy[cand]])
        self._cell_bits = np.where(cand == e, 0, np.left_shift(1, self._poly[cand])).astype(bits_dtype)

    def mask(self, xy_m: np.ndarray) -> np.ndarray:
        """Per-polygon membership.

        Args:
            xy_m: (M, 2) points, m.

        Returns:
            (M, num_polygons) bool: ``[m, j]`` is True if point m is inside polygon j.
        """
        q = _as_points(xy_m, "xy_m", "(M, 2)")
        m, n = q.shape[0], self.num_polygons
        if n == 0 or m == 0:
            return np.zeros((m, n), dtype=bool)
        fb = np.floor(np.clip((q[:, 1] - self._y0_m) / self._band_m, -1.0, self._num_bands))
        inside = (fb >= 0) & (fb < self._num_bands)
        row = np.where(inside, self._row_of_band[np.where(inside, fb, 0).astype(np.int64)], 0)
        cand = _gather_rows(self._table, self._row_count, row)
        px, py = q[:, :1], q[:, 1:]
        y1 = self._y1[cand]
        straddles = (y1 > py) != (self._y2[cand] > py)
        # (py - y1) / dy lies in [0, 1] where the edge straddles py, so the crossing x is exact even
        # for nearly horizontal edges; elsewhere it may overflow, but those entries are masked.
        with np.errstate(over="ignore", invalid="ignore"):
            cross = straddles & (px < self._x1[cand] + (py - y1) / self._dy[cand] * self._dx[cand])
        key = (np.arange(m)[:, None] * n + self._poly[cand]).ravel()
        counts = np.bincount(key[cross.ravel()], minlength=m * n).reshape(m, n)
        return (counts & 1) == 1  # integer parity: a float remainder costs ten times more

    def contains(self, xy_m: np.ndarray, check: bool = True) -> np.ndarray:
        """(M, 2) points, m -> (M,) bool: inside any polygon.

        The crossing test of :meth:`mask`, with the same arithmetic, on the few edges of each point's
        cell that its parity depends on (see :meth:`_build_cells`); per-polygon parities as bits of
        one integer (up to 64 polygons) rather than a (M, polygons) count table. ``check=False``
        skips validating ``xy_m`` (a float64 (M, 2) array the caller has checked to be finite).
        """
        if self._cell_row is None:
            return self.mask(xy_m).any(axis=1)
        return self._crossing_parity(_as_points(xy_m, "xy_m", "(M, 2)") if check else xy_m) != 0

    def _crossing_parity(self, q: np.ndarray) -> np.ndarray:
        """(M,) even-odd crossing parities of (M, 2) points, polygon j in bit j (<= 64 polygons)."""
        px, py = q[:, 0], q[:, 1]
        cell = self._cell_x_m.searchsorted(px, side="right")
        cell *= self._cell_rows
        cell += self._cell_y_m.searchsorted(py, side="right")
        row = self._cell_row.take(cell)
        x1, y1, y2, dx, dy = self._cell_planes.take(row, axis=2)  # (C, M) each
        if self._cell_rows_split:  # every candidate straddles (padding: its bits are 0)
            cross = px < x1 + (py - y1) / dy * dx
        else:
            straddles = (y1 > py) != (y2 > py)
            with np.errstate(over="ignore", invalid="ignore"):  # as in mask: overflow only where masked
                cross = px < x1 + (py - y1) / dy * dx
            cross &= straddles
        parity = np.bitwise_xor.reduce(self._cell_bits.take(row, axis=1) * cross, axis=0)
        parity ^= self._cell_base.take(cell)
        return parity


def point_in_polygons(xy_m: np.ndarray, polygons: Sequence[np.ndarray]) -> np.ndarray:
    """One-off even-odd test: is each point inside any of ``polygons``?

    Builds a :class:`PolygonIndex` per call; build one yourself to test many batches.

    Args:
        xy_m: (M, 2) points, m.
        polygons: (n_i, 2) vertex arrays (exterior rings, not closed), m.

    Returns:
        (M,) bool.
    """
    return PolygonIndex(polygons).contains(xy_m)


def _stack_tables(first: _CorridorTable, second: _CorridorTable, segs: _Segments) -> _CorridorTable:
    """Rows of ``first`` then of ``second`` (lane l of ``second`` is row L + l), padded to one width
    with the sentinel segment (s0 0), as the tables pad their own rows."""
    s = segs.count
    pad = np.array([segs.ax[s], segs.ay[s], segs.ex[s], segs.ey[s], segs.inv_len2[s], segs.len_m[s], 0.0])
    width = max(first.planes.shape[2], second.planes.shape[2])
    planes = np.empty((7, first.planes.shape[1] + second.planes.shape[1], width))
    planes[...] = pad[:, None, None]
    planes[:, : first.planes.shape[1], : first.planes.shape[2]] = first.planes
    planes[:, first.planes.shape[1] :, : second.planes.shape[2]] = second.planes
    return _CorridorTable(planes, np.concatenate([first.count, second.count]))


@dataclass(frozen=True)
class _CorridorTable:
    """Per reference lane, its corridor's segments as padded (L, C) planes.

    ``planes`` (7, L, C) stacks ``ax, ay, ex, ey, inv_len2, len_m`` of :class:`_Segments`
    (padding: the sentinel) and ``s0_m``, the arc length of each segment start from the reference
    lane's start along the corridor (negative on predecessors), so a query gathers its rows of
    all seven in one call; ``count`` (L,) the real segments of each row.
    """

    planes: np.ndarray
    count: np.ndarray
    by_column: np.ndarray = dataclasses.field(init=False, repr=False)

    def __post_init__(self) -> None:
        # (7, C, L) copy: a query gathers (7, C, M), whose (C, M) planes reduce over C quickly
        object.__setattr__(self, "by_column", np.ascontiguousarray(self.planes.transpose(0, 2, 1)))


def _at_first_min(d2: np.ndarray, values: np.ndarray) -> np.ndarray:
    """(M,) ``values[argmin(d2, axis=0), m]`` of (C, M) arrays (first minimum on ties).

    A scan over a few columns beats argmin, which is slow on a short reduction axis.
    """
    c, m = d2.shape
    if c > 8:
        return values.take(d2.argmin(axis=0) * m + np.arange(m))
    best, out = d2[0], values[0]
    for j in range(1, c):
        closer = d2[j] < best  # strict: ties keep the earlier column
        out = np.where(closer, values[j], out)
        if j + 1 < c:
            best = np.where(closer, d2[j], best)
    return out


def _narrow_corridor_arcs(cols: np.ndarray, lane: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(M,) arc lengths of (2, M) points ``q`` on the corridors of ``lane`` (M,), from a table of few
    columns, ``cols`` (7, C, L) as :attr:`_CorridorTable.by_column`: :meth:`LaneIndex.corridor_arcs_m`.

    Column by column, with :func:`_seg_dist2_xy`'s operations in its order and the first minimum
    kept as :func:`_at_first_min` keeps it, so bit-identical to the block; more calls, but the
    (7, M) gather and every intermediate are allocated once and reused (fresh memory is slow to
    touch), column 0 writing straight into the running minimum and result.
    """
    m = lane.shape[0]
    g = np.empty((cols.shape[0], m))  # the column's ax, ay, ex, ey, inv_len2, len_m, s0_m
    prod, t, closer = np.empty((2, m)), np.empty(m), np.empty(m, dtype=bool)
    best, out = np.empty(m), np.empty(m)
    for j in range(cols.shape[1]):
        cols[:, j].take(lane, axis=1, out=g, mode="clip")  # "clip": the lanes are valid, no buffering
        s_j, d2_j = (out, best) if j == 0 else (t, g[2])
        d = np.subtract(q, g[:2], out=g[:2])
        np.multiply(d, g[2:4], out=prod)
        np.add(prod[0], prod[1], out=s_j)  # t
        s_j *= g[4]
        s_j.clip(0.0, 1.0, out=s_j)
        np.multiply(s_j, g[2:4], out=prod)
        d -= prod
        d *= d
        np.add(d[0], d[1], out=d2_j)  # ex is spent: d2 may overwrite it
        s_j *= g[5]
        s_j += g[6]  # s0 + t * len, as _project computes it
        if j:
            np.less(d2_j, best, out=closer)  # strict: ties keep the earlier column
            np.copyto(out, s_j, where=closer)
            if j + 1 < cols.shape[1]:
                np.copyto(best, d2_j, where=closer)
    return out


def _chain_gaps(start: int, links: Sequence[Sequence[int]], length_m: np.ndarray, reach_m: float) -> dict[int, float]:
    """Lanes reached from ``start`` through ``links`` within ``reach_m``, with their gap, m.

    The gap of a lane is the shortest arc length between ``start`` and it (0 for a direct link);
    a lane is kept while its gap is < ``reach_m``, so every branch covers at least ``reach_m``
    beyond ``start`` or ends. Dijkstra order makes cycles and diamonds terminate with each lane
    once, at its shortest gap.
    """
    gaps: dict[int, float] = {}
    heap = [(0.0, j) for j in links[start]]
    while heap:
        gap, j = heapq.heappop(heap)
        if gap >= reach_m:
            break
        if j == start or j in gaps:
            continue
        gaps[j] = gap
        for k in links[j]:
            heapq.heappush(heap, (gap + float(length_m[j]), k))
    return gaps


def _corridor_offsets(
    lane: int,
    successors: Sequence[Sequence[int]],
    predecessors: Sequence[Sequence[int]],
    length_m: np.ndarray,
    reach_m: float,
) -> list[tuple[int, float]]:
    """(lane index, arc length of its start from ``lane``'s start) of ``lane``'s corridor.

    The reference lane comes first at offset 0, then the other lanes in index order. A lane
    reachable both ways (a loop) is placed on the side with the smaller gap, ahead on a tie.
    """
    ahead = _chain_gaps(lane, successors, length_m, reach_m)
    behind = _chain_gaps(lane, predecessors, length_m, reach_m)
    offsets = {j: float(length_m[lane]) + g for j, g in ahead.items() if g <= behind.get(j, math.inf)}
    offsets.update({j: -(g + float(length_m[j])) for j, g in behind.items() if g < ahead.get(j, math.inf)})
    return [(lane, 0.0), *sorted(offsets.items())]


class LaneIndex:
    """Vectorised lane-map geometry, built once per map with :meth:`from_proto`.

    Attributes:
        lane_ids: (L,) lane ids in map order; lane indices below index this tuple.
        lane_length_m: (L,) centreline arc length, m.
        lane_width_m: (L,) lane width, m.
        successors: Per lane, indices of its successor lanes: the lane's ``successors`` plus every
            lane naming it as a predecessor (maps that fill one side only still link up).
        predecessors: Per lane, the symmetric counterpart of ``successors``.
        dangling_references: (lane id, field, missing id) for every successor / predecessor id
            that names no lane of the map; dropped (a map excerpt references lanes outside it).
        drivable_areas: Index of the drivable-area polygons.
        crosswalks: Index of the crosswalk polygons.
        search_radius_m: Exactness radius of the nearest-segment grid (see the module docstring).
        dropped_geometry: Degenerate elements :meth:`from_proto` dropped (none when built directly).
    """

    def __init__(
        self,
        lane_ids: Sequence[str],
        centerlines_m: Sequence[np.ndarray],
        widths_m: Sequence[float],
        successors: Sequence[Sequence[int]],
        drivable_areas: PolygonIndex,
        crosswalks: PolygonIndex,
        cell_size_m: float = 10.0,
        search_radius_m: float | None = None,
        dangling_references: Sequence[tuple[str, str, str]] = (),
    ) -> None:
        """Index validated lanes; prefer :meth:`from_proto`.

        Args:
            lane_ids: L unique lane ids.
            centerlines_m: L (n_i >= 2, 2) centreline polylines in traffic direction, m.
            widths_m: L lane widths, m (finite, >= 0).
            successors: Per lane, successor lane indices (predecessors are derived from these).
            drivable_areas: Drivable-area polygons.
            crosswalks: Crosswalk polygons.
            cell_size_m: Side of the nearest-segment grid cells, m.
            search_radius_m: Exactness radius of the grid (default ``cell_size_m``): queries farther
                than this from every lane fall back to brute force.
            dangling_references: Recorded in :attr:`dangling_references`.

        Raises:
            GraphsimInputError: Naming the lane and field at fault.
        """
        n = len(lane_ids)
        if not (len(centerlines_m) == len(widths_m) == len(successors) == n):
            raise GraphsimInputError("lane_ids, centerlines_m, widths_m and successors differ in length")
        radius_m = cell_size_m if search_radius_m is None else search_radius_m
        for name, value in (("cell_size_m", cell_size_m), ("search_radius_m", radius_m)):
            if not (math.isfinite(value) and value > 0):
                raise GraphsimInputError(f"{name} must be finite and > 0, got {value}")
        lines = []
        for i, line in enumerate(centerlines_m):
            c = np.array(line, dtype=np.float64)
            where = f"lane '{lane_ids[i]}' (lanes[{i}]) field 'centerline'"
            if c.ndim != 2 or c.shape[1] != 2 or c.shape[0] < 2:
                raise GraphsimInputError(f"{where}: needs >= 2 points, got shape {c.shape}")
            bad = np.flatnonzero(~np.isfinite(c).all(axis=1))
            if bad.size:
                raise GraphsimInputError(f"{where}[{bad[0]}] has non-finite coordinates {tuple(c[bad[0]])}")
            c.flags.writeable = False
            lines.append(c)
        width = np.array(widths_m, dtype=np.float64).reshape(n)
        for i in np.flatnonzero(~(np.isfinite(width) & (width >= 0))):
            raise GraphsimInputError(
                f"lane '{lane_ids[i]}' (lanes[{i}]) field 'width' must be finite and >= 0, got {width[i]}"
            )
        succ: list[set[int]] = [set() for _ in range(n)]
        pred: list[set[int]] = [set() for _ in range(n)]
        for i, links in enumerate(successors):
            for j in links:
                if not 0 <= j < n:
                    raise GraphsimInputError(f"lane '{lane_ids[i]}' (lanes[{i}]) field 'successors': no lane index {j}")
                succ[i].add(int(j))
                pred[int(j)].add(i)
        self.lane_ids: tuple[str, ...] = tuple(lane_ids)
        self.successors: tuple[tuple[int, ...], ...] = tuple(tuple(sorted(s)) for s in succ)
        self.predecessors: tuple[tuple[int, ...], ...] = tuple(tuple(sorted(p)) for p in pred)
        self.dangling_references: tuple[tuple[str, str, str], ...] = tuple(dangling_references)
        self.drivable_areas = drivable_areas
        self.crosswalks = crosswalks
        self.search_radius_m = float(radius_m)
        self.dropped_geometry = DroppedGeometry()
        self._centerlines = tuple(lines)
        self._segs = _Segments.from_centerlines(lines)
        self.lane_width_m = width
        self.lane_length_m = np.bincount(self._segs.lane[:-1], weights=self._segs.len_m[:-1], minlength=n)
        for arr in (self.lane_width_m, self.lane_length_m):
            arr.flags.writeable = False
        half = np.append(width / 2.0, -1.0)[self._segs.lane]  # sentinel lane -1 picks the -1 entry
        self._half_width2 = np.where(half >= 0, half * half, -1.0)
        self._grids = self._build_grids(float(cell_size_m), self.search_radius_m)
        self._corridor_cache: dict[float, _CorridorTable] = {}
        self._stacked_cache: dict[float, _CorridorTable] = {}
        self._search_grids: dict[float, _SegmentGrid | None] = {}

    def _build_grids(self, cell_m: float, radius_m: float) -> tuple[_SegmentGrid, ...]:
        """Grid levels, each 4x coarser with a 4x larger exactness radius than the one before, up to
        the map's size; points beyond the last level's radius are searched by brute force."""
        segs, n = self._segs, self._segs.count
        xs = np.concatenate([segs.ax[:n], segs.ax[:n] + segs.ex[:n], [0.0]])
        ys = np.concatenate([segs.ay[:n], segs.ay[:n] + segs.ey[:n], [0.0]])
        diag_m = float(np.hypot(np.ptp(xs[:-1] if n else xs), np.ptp(ys[:-1] if n else ys)))
        grids = [_SegmentGrid.build(segs, cell_m, radius_m)]
        while grids[-1].radius_m < diag_m and len(grids) < _MAX_GRID_LEVELS:
            coarser = _SegmentGrid.build(segs, grids[-1].cell_m * 4.0, grids[-1].radius_m * 4.0)
            if 2 * coarser.table.shape[1] > n:  # about as wide as a brute-force search: use that
                break
            grids.append(coarser)
        return tuple(grids)

    @classmethod
    def from_proto(
        cls,
        lane_map: pb.LaneMap,
        cell_size_m: float = 10.0,
        search_radius_m: float | None = None,
        strict: bool = False,
    ) -> LaneIndex:
        """Validate and index a :class:`pb.LaneMap`.

        Args:
            lane_map: The map.
            cell_size_m: Side of the spatial-index cells and polygon bands, m.
            search_radius_m: Exactness radius of the nearest-segment grid (default ``cell_size_m``).
            strict: Raise on successor / predecessor ids naming no lane of the map. By default they
                are dropped with a warning and listed in :attr:`dangling_references`, because a map
                excerpt (AV2 log maps) references lanes outside it.

        Degenerate elements (zero-length lanes, polygons with fewer than 3 distinct points or zero
        area) are dropped with one warning and counted in :attr:`dropped_geometry`
        (:func:`graphsim.runtime.mapgeometry.drop_degenerate`).

        Raises:
            GraphsimInputError: Naming the lane (or polygon) id and field: an empty or duplicate lane
                id, non-finite coordinates, a negative or non-finite width, and (``strict``) an
                unknown lane reference.
        """
        lane_map, dropped_geometry = drop_degenerate(lane_map)
        if dropped_geometry.total:
            warnings.warn(dropped_geometry.message(), stacklevel=2)
        index_of: dict[str, int] = {}
        for i, lane in enumerate(lane_map.lanes):
            if not lane.id:
                raise GraphsimInputError(f"lane_map.lanes[{i}] field 'id' is empty")
            if lane.id in index_of:
                raise GraphsimInputError(
                    f"lane_map.lanes[{i}] field 'id': duplicate lane id '{lane.id}' (also lanes[{index_of[lane.id]}])"
                )
            index_of[lane.id] = i
        lines = [
            _ring_array(lane.centerline, f"lane '{lane.id}' (lanes[{i}]) field 'centerline'", 2)
            for i, lane in enumerate(lane_map.lanes)
        ]
        succ: list[list[int]] = [[] for _ in lane_map.lanes]
        dangling = []
        for i, lane in enumerate(lane_map.lanes):
            for field_name, refs in (("successors", lane.successors), ("predecessors", lane.predecessors)):
                for ref in refs:
                    j = index_of.get(ref)
                    if j is None:
                        if strict:
                            raise GraphsimInputError(f"lane '{lane.id}' field '{field_name}': no lane with id '{ref}'")
                        dangling.append((lane.id, field_name, ref))
                    elif field_name == "successors":
                        succ[i].append(j)
                    else:
                        succ[j].append(i)
        if dangling:
            warnings.warn(
                f"lane map: dropped {len(dangling)} successor/predecessor reference(s) to lanes not in the map, "
                f"e.g. lane '{dangling[0][0]}' field '{dangling[0][1]}' -> '{dangling[0][2]}'",
                stacklevel=2,
            )
        index = cls(
            lane_ids=[lane.id for lane in lane_map.lanes],
            centerlines_m=lines,
            widths_m=[lane.width for lane in lane_map.lanes],
            successors=succ,
            drivable_areas=PolygonIndex.from_proto(lane_map.drivable_areas, "lane_map.drivable_areas", cell_size_m),
            crosswalks=PolygonIndex.from_proto(lane_map.crosswalks, "lane_map.crosswalks", cell_size_m),
            cell_size_m=cell_size_m,
            search_radius_m=search_radius_m,
            dangling_references=dangling,
        )
        index.dropped_geometry = dropped_geometry
        return index

    @property
    def num_lanes(self) -> int:
        """L, the number of lanes."""
        return len(self.lane_ids)

    def centerline(self, lane: int) -> np.ndarray:
        """(n, 2) read-only centreline of lane index ``lane`` in traffic direction, m."""
        return self._centerlines[lane]

    def nearest_lane(self, xy_m: np.ndarray, max_dist_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Nearest lane centreline of each point.

        Args:
            xy_m: (M, 2) points, m.
            max_dist_m: Lanes farther than this (Euclidean distance to the centreline polyline) do
                not count, m; may be ``inf``.

        Returns:
            ``lane_idx`` (M,) int64, -1 where no centreline is within ``max_dist_m``, and ``dist_m``
            (M,) float64 distance to it, ``inf`` where none. Ties go to the lowest lane index.
        """
        q = _as_points(xy_m, "xy_m", "(M, 2)")
        if not max_dist_m >= 0:
            raise GraphsimInputError(f"max_dist_m must be >= 0, got {max_dist_m}")
        m = q.shape[0]
        if self.num_lanes == 0 or m == 0:
            return np.full(m, -1, dtype=np.int64), np.full(m, np.inf)
        seg, d2 = self._nearest_segments(q, max_dist_m)
        dist = np.sqrt(d2)
        ok = dist <= max_dist_m
        return np.where(ok, self._segs.lane[seg], -1), np.where(ok, dist, np.inf)

    def nearest_lane_and_arc_m(
        self, xy_m: np.ndarray, max_dist_m: float, check: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`nearest_lane` and the arc length of each point's projection onto that lane.

        The arc length is the reference projection of :meth:`along_lane_m` (onto the lane itself,
        from its start), bit-identical to it: the nearest segment of the map is the nearest of its
        lane, lowest id on ties either way. The first call with a new ``max_dist_m`` beyond
        :attr:`search_radius_m` builds a grid exact up to it (:meth:`prepare_lane_search`), so a
        query is one grid lookup.

        Args:
            xy_m: (M, 2) points, m.
            max_dist_m: As for :meth:`nearest_lane`, m.
            check: Validate ``xy_m``; False for a float64 (M, 2) array the caller has checked to be
                finite.

        Returns:
            ``lane_idx`` (M,) int64 as :meth:`nearest_lane` gives it, and ``s_m`` (M,) float64, the
            arc length from the lane's start, m (NaN where ``lane_idx`` is -1).
        """
        q = _as_points(xy_m, "xy_m", "(M, 2)") if check else xy_m
        if not max_dist_m >= 0:
            raise GraphsimInputError(f"max_dist_m must be >= 0, got {max_dist_m}")
        m = q.shape[0]
        if self.num_lanes == 0 or m == 0:
            return np.full(m, -1, dtype=np.int64), np.full(m, np.nan)
        grid = self._search_grid(max_dist_m)
        if grid is not None and grid.table.shape[1] <= _PADDED_MAX_WIDTH:
            # one padded (C, M) block of every candidate's distance, arc length and lane; the rows hold
            # their segments ascending, then the sentinel (~1e60 m² away), so argmin picks as above
            cols = self._segs.planes.take(grid.seg_columns.take(grid.rows(q), axis=1), axis=1)
            d2c, s_c = _seg_dist2_xy(q.T[:, None, :], cols[:2], cols[2:4], cols[4])
            s_c *= cols[6]
            s_c += cols[5]  # s0 + t * len
            pick = d2c.argmin(axis=0)
            pick *= m
            pick += np.arange(m)
            ok = np.sqrt(d2c.take(pick)) <= max_dist_m
            lane = cols[7].take(pick).astype(np.int64)
            return np.where(ok, lane, -1), np.where(ok, s_c.take(pick), np.nan)
        if grid is None:
            seg, d2 = self._nearest_segments(q, max_dist_m)
            _, t = self._segs.dist2(q[:, 0], q[:, 1], seg)
        else:
            seg, d2, t = self._grid_nearest(grid, q)
        ok = np.sqrt(d2) <= max_dist_m
        s_m = np.take(self._segs.s0_m, seg) + t * np.take(self._segs.len_m, seg)
        return np.where(ok, np.take(self._segs.lane, seg), -1), np.where(ok, s_m, np.nan)

    def prepare_lane_search(self, max_dist_m: float) -> None:
        """Build the grid of :meth:`nearest_lane_and_arc_m` for ``max_dist_m`` now rather than on first use."""
        self._search_grid(max_dist_m)

    def _search_grid(self, max_dist_m: float) -> _SegmentGrid | None:
        """A grid exact up to ``max_dist_m`` (cached), or None where the grid levels answer instead:
        beyond 4x the finest level's radius (the candidate lists, and the build, grow with its
        square) or where it would be about as wide as a brute-force search (as in :meth:`_build_grids`)."""
        if max_dist_m <= self._grids[0].radius_m:
            return self._grids[0]
        key = float(max_dist_m)
        if key not in self._search_grids:
            grid = None
            if key <= 4.0 * self._grids[0].radius_m:
                grid = _SegmentGrid.build(self._segs, self._grids[0].cell_m, key)
                if 2 * grid.table.shape[1] > self._segs.count:
                    grid = None
            self._search_grids[key] = grid
        return self._search_grids[key]

    def _nearest_segments(self, q: np.ndarray, max_dist_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Nearest segment of each (M >= 1, 2) point (lowest id on ties) and its squared distance,
        exact wherever that distance is <= ``max_dist_m``."""
        m = q.shape[0]
        seg = np.empty(m, dtype=np.int64)
        d2 = np.empty(m)
        todo = np.arange(m)
        # A grid level proves the nearest segment only within its radius; the points it cannot
        # decide (and that may still have a lane within max_dist_m) go to the next, coarser level.
        for grid in self._grids:
            seg[todo], d2[todo], _ = self._grid_nearest(grid, q[todo])
            if max_dist_m <= grid.radius_m:
                break
            todo = todo[d2[todo] > grid.radius_m**2]
            if not todo.size:
                break
        else:
            seg[todo], d2[todo] = self._segs.brute_nearest(q[todo])
        return seg, d2

    def _grid_nearest(self, grid: _SegmentGrid, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
            cols = self._segs.planes[:5].take(cand, axis=1)
            d2c, tc = _seg_dist2_xy(q.T[:, None, :], cols[:2], cols[2:4], cols[4])
            col = d2c.argmin(axis=0)
            col *= m
            col += np.arange(m)
            seg = cand.take(col)
            # a point without candidates gets the sentinel at ~1e60 m²: beyond every radius, as inf is
            return seg, d2c.take(col), tc.take(col)
        seg = np.full(m, self._segs.count, dtype=np.int64)
        best_d2 = np.full(m, np.inf)
        t = np.zeros(m)
        point, k = repeat_arange(count)  # grid.candidate_pairs(q), on the rows already looked up
        if point.size:
            cand = grid.table[row[point], k]
            d2c, tc = self._segs.dist2(q[point, 0], q[point, 1], cand)
            has = count > 0
            best_d2[has] = np.minimum.reduceat(d2c, (np.cumsum(count) - count)[has])
            hit = np.flatnonzero(d2c == best_d2[point])  # ascending: the first per point is the lowest id
            first = hit[np.concatenate([[True], point[hit[1:]] != point[hit[:-1]]])]
            seg[point[first]] = cand[first]
            t[point[first]] = tc[first]
        return seg, best_d2, t

    def is_drivable(self, xy_m: np.ndarray, check: bool = True) -> np.ndarray:
        """Whether each point lies on the drivable area.

        Inside any drivable-area polygon (even-odd rule). A map without drivable areas falls back
        to lane corridors: within ``width / 2`` of some lane's centreline (lanes of width 0 then
        count only on their centreline).

        Args:
            xy_m: (M, 2) points, m.
            check: Validate ``xy_m``; False for a float64 (M, 2) array the caller has checked to be
                finite (saves the checks' calls on hot paths).

        Returns:
            (M,) bool.
        """
        if self.drivable_areas.num_polygons:
            return self.drivable_areas.contains(xy_m, check)
        q = _as_points(xy_m, "xy_m", "(M, 2)")
        if self.num_lanes == 0:
            return np.zeros(q.shape[0], dtype=bool)
        point, cand = self._grids[0].candidate_pairs(q)
        d2c, _ = self._segs.dist2(q[point, 0], q[point, 1], cand)
        on = np.zeros(q.shape[0], dtype=bool)
        on[point[d2c <= self._half_width2[cand]]] = True
        if self.lane_width_m.max() / 2.0 > self.search_radius_m:
            # Lanes wider than the grid's exactness radius: check the undecided points against all.
            rest = np.flatnonzero(~on)
            segs = np.arange(self._segs.count)
            step = max(1, _CHUNK_PAIRS // max(segs.size, 1))
            for i in range(0, rest.size, step):
                q_rest = q[rest[i : i + step]]
                d2, _ = self._segs.dist2(q_rest[:, :1], q_rest[:, 1:], segs[None, :])
                on[rest[i : i + step]] = (d2 <= self._half_width2[segs]).any(axis=1)
        return on

    def in_crosswalk(self, xy_m: np.ndarray) -> np.ndarray:
        """(M, 2) points, m -> (M,) bool: inside any crosswalk polygon (even-odd rule)."""
        return self.crosswalks.contains(xy_m)

    def corridor_arcs_m(self, lane_idx: np.ndarray, xy_m: np.ndarray, reach_m: float, check: bool = True) -> np.ndarray:
        """Arc length of each point projected onto the corridor of its own lane, flat pairs.

        ``project_to_corridor(lane_idx, xy_m[:, None], reach_m)[0][:, 0]``, bit-identical, in fewer
        numpy calls (no distances, no (M, 1) query layout).

        Args:
            lane_idx: (M,) lane indices.
            xy_m: (M, 2) points, m.
            reach_m: Corridor reach, m.
            check: Validate the inputs; False for an int64 ``lane_idx`` of valid lanes and a float64
                ``xy_m`` of as many finite points (saves the checks' calls on hot paths).

        Returns:
            (M,) float64 arc length from the lane's start in traffic direction, m.
        """
        lane, q = lane_idx, xy_m
        if check:
            lane = self._validated_lanes(lane_idx)
            q = _as_points(xy_m, "xy_m", "(M, 2)")
            if q.shape[0] != lane.shape[0]:
                raise GraphsimInputError(f"xy_m has {q.shape[0]} rows for {lane.shape[0]} lanes")
        table = self._corridors(reach_m)
        cols = table.by_column
        if cols.shape[1] > _PADDED_MIN_WIDTH:  # cut to the widest requested corridor
            cols = cols[:, : max(int(table.count[lane].max(initial=0)), 1)]
        if cols.shape[1] > _PADDED_MIN_WIDTH:  # one (7, C, M) block, in few calls
            cols = cols.take(lane, axis=2)
            d2, t = _seg_dist2_xy(q.T[:, None, :], cols[:2], cols[2:4], cols[4])
            t *= cols[5]
            t += cols[6]  # s0 + t * len, as _project computes it
            return _at_first_min(d2, t)
        return _narrow_corridor_arcs(cols, lane, q.T)

    def prepare_corridors(self, reach_m: float) -> None:
        """Build the corridor caches for ``reach_m`` now rather than on the first query using them."""
        self._stacked(reach_m)

    def _stacked(self, reach_m: float) -> _CorridorTable:
        """The corridors of ``reach_m`` stacked over the lanes themselves (reach 0), cached."""
        key = float(reach_m)
        table = self._stacked_cache.get(key)
        if table is None:
            table = _stack_tables(self._corridors(key), self._corridors(0.0), self._segs)
            self._stacked_cache[key] = table
        return table

    def _corridors(self, reach_m: float) -> _CorridorTable:
        if not reach_m >= 0:
            raise GraphsimInputError(f"reach_m must be >= 0, got {reach_m}")
        key = float(reach_m)
        table = self._corridor_cache.get(key)
        if table is None:
            table = self._build_corridors(key)
            self._corridor_cache[key] = table
        return table

    def _build_corridors(self, reach_m: float) -> _CorridorTable:
        segs = self._segs
        first = np.searchsorted(segs.lane[:-1], np.arange(self.num_lanes))
        count = np.bincount(segs.lane[:-1], minlength=self.num_lanes)
        per_lane = []
        for lane in range(self.num_lanes):
            parts = _corridor_offsets(lane, self.successors, self.predecessors, self.lane_length_m, reach_m)
            ids = np.concatenate([np.arange(first[j], first[j] + count[j]) for j, _ in parts])
            offsets = np.concatenate([np.full(count[j], off) for j, off in parts])
            per_lane.append((ids, offsets + segs.s0_m[ids]))
        width = max((ids.size for ids, _ in per_lane), default=1)
        seg = np.full((self.num_lanes, width), segs.count, dtype=np.int64)
        s0 = np.zeros((self.num_lanes, width))
        for lane, (ids, s0_m) in enumerate(per_lane):
            seg[lane, : ids.size] = ids
            s0[lane, : ids.size] = s0_m
        count = np.array([ids.size for ids, _ in per_lane], dtype=np.int64)
        planes = np.stack(
            [segs.ax[seg], segs.ay[seg], segs.ex[seg], segs.ey[seg], segs.inv_len2[seg], segs.len_m[seg], s0]
        )
        return _CorridorTable(planes, count)

    def _validated_lanes(self, lane_idx: np.ndarray) -> np.ndarray:
        idx = np.asarray(lane_idx)
        if idx.ndim != 1 or not (idx.dtype.kind in "iu" or idx.size == 0):  # np.issubdtype is slow
            raise GraphsimInputError(f"lane_idx must be a 1-D integer array, got {idx.dtype} {idx.shape}")
        if idx.size and (idx.min() < 0 or idx.max() >= self.num_lanes):
            raise GraphsimInputError(f"lane_idx must lie in [0, {self.num_lanes}), got {idx.min()}..{idx.max()}")
        return idx.astype(np.int64, copy=False)

    @staticmethod
    def _project(table: _CorridorTable, lane: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length and squared distance of (P, K, 2) points projected onto corridors of (P,) lanes."""
        width = max(int(table.count[lane].max(initial=0)), 1)  # the widest requested corridor
        ax, ay, ex, ey, inv_len2, len_m, s0_m = np.take(table.planes[:, :, :width], lane, axis=1)  # (P, C) each
        d2c, t = _seg_dist2(
            q[:, :, :1], q[:, :, 1:], ax[:, None], ay[:, None], ex[:, None], ey[:, None], inv_len2[:, None]
        )
        col = np.argmin(d2c, axis=2)  # (P, K)
        # flat gathers: take_along_axis builds index grids, which costs more than the projection here
        p, k = col.shape
        pick = np.arange(p * k).reshape(p, k) * width + col
        seg = np.arange(p)[:, None] * width + col
        s_m = np.take(s0_m, seg) + np.take(t, pick) * np.take(len_m, seg)
        return s_m, np.take(d2c, pick)

    def project_to_corridor(
        self, lane_idx: np.ndarray, query_xy_m: np.ndarray, reach_m: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Project points onto the nearest point of each reference lane's corridor.

        The corridor of a lane is the lane plus its predecessors chained backwards and successors
        chained forwards, every branch, until each covers at least ``reach_m`` of arc length beyond
        the lane's ends (or the map ends); each lane appears once, at its shortest-path offset.

        Args:
            lane_idx: (P,) reference lane indices.
            query_xy_m: (P, K, 2) points, m; row p is projected onto the corridor of ``lane_idx[p]``.
            reach_m: Corridor reach, m (>= 0, may be ``inf``); corridors are cached per value.

        Returns:
            ``s_m`` (P, K): arc length of the projection from the reference lane's start in traffic
            direction (negative on predecessors), m; ``dist_m`` (P, K): distance to it, m.
        """
        lane = self._validated_lanes(lane_idx)
        q = _as_points(query_xy_m, "query_xy_m", "(P, K, 2)")
        if q.shape[0] != lane.shape[0]:
            raise GraphsimInputError(f"query_xy_m has {q.shape[0]} rows for {lane.shape[0]} lanes")
        s_m, d2 = self._project(self._corridors(reach_m), lane, q)
        return s_m, np.sqrt(d2)

    def along_lane_m(
        self, lane_idx: np.ndarray, ref_xy_m: np.ndarray, query_xy_m: np.ndarray, reach_m: float
    ) -> np.ndarray:
        """Signed distance along the reference lane's corridor in the direction of traffic.

        The reference point is projected onto its lane itself, the queries onto the lane's corridor
        (see :meth:`project_to_corridor`); the result is s(query) - s(ref).

        Cost: P x K x (segments of the widest requested corridor) point-segment distances, exact.
        To evaluate only some (row, query) pairs, pass them flat as P = pairs, K = 1. The first
        call with a new ``reach_m`` builds that corridor cache (:meth:`prepare_corridors`).

        Args:
            lane_idx: (P,) reference lane per row, e.g. the target pedestrian's nearest lane.
            ref_xy_m: (P, 2) reference points (the pedestrians), m.
            query_xy_m: (P, K, 2) query points (the other objects), m.
            reach_m: Corridor reach, m.

        Returns:
            (P, K) float64, m: positive where the query is downstream of (ahead of, in traffic
            direction) the reference, negative upstream.
        """
        lane = self._validated_lanes(lane_idx)
        ref = _as_points(ref_xy_m, "ref_xy_m", "(P, 2)")
        q = _as_points(query_xy_m, "query_xy_m", "(P, K, 2)")
        if not ref.shape[0] == q.shape[0] == lane.shape[0]:
            raise GraphsimInputError(
                f"lane_idx, ref_xy_m and query_xy_m disagree on P: {lane.shape[0]}, {ref.shape[0]}, {q.shape[0]}"
            )
        s_ref, _ = self._project(self._corridors(0.0), lane, ref[:, None, :])
        s_q, _ = self._project(self._corridors(reach_m), lane, q)
        return s_q - s_ref
