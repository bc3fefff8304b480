"""Even-odd point-in-polygon tests over many polygons (drivable areas, crosswalks)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.common.ragged import repeat_arange
from graphsim.runtime.lanes.geometry import (
    FAR_M,
    MAX_CELLS,
    SLACK_M,
    as_points,
    gather_rows,
    pad_groups,
    ring_array,
)
from graphsim.runtime.proto import pb

# At most this many rows (distinct edge end y values) and cells in a polygon index's cell table.
_MAX_CELL_ROWS = 1 << 10
_MAX_POLYGON_CELLS = 1 << 16
# Polygons per parity word of the cell index. An index of more (a real city's drivable area has
# thousands) is split into spatially compact groups of at most this many, each with its own cells:
# the fallback of one (points, polygons) count table needed tens of GiB for a city's kerb probes.
_GROUP_POLYGONS = 64
# Points per block of a :meth:`PolygonIndex.contains` query: its (candidates, points) planes stay a
# few MiB however many points are asked at once.
_CONTAINS_BLOCK_POINTS = 1 << 16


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
        rings = [ring_array(p.points, f"{where}[{i}] (id '{p.id}') field 'points'", 3) for i, p in enumerate(polygons)]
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
        self._y1 = np.append(p1[:, 1], FAR_M)
        self._y2 = np.append(p2[:, 1], FAR_M)
        self._dx = np.append(p2[:, 0] - p1[:, 0], 0.0)
        self._dy = np.append(p2[:, 1] - p1[:, 1], 1.0)
        self._poly = np.append(poly, 0)
        y_lo, y_hi = np.minimum(p1[:, 1], p2[:, 1]), np.maximum(p1[:, 1], p2[:, 1])
        self._y0_m = float(y_lo.min()) if e else 0.0
        extent = float(y_hi.max()) - self._y0_m if e else 0.0
        self._band_m = max(band_m, extent / MAX_CELLS)
        self._num_bands = int(extent // self._band_m) + 1
        b_lo = np.floor((y_lo - SLACK_M - self._y0_m) / self._band_m).clip(0, self._num_bands - 1).astype(np.int64)
        b_hi = np.floor((y_hi + SLACK_M - self._y0_m) / self._band_m).clip(0, self._num_bands - 1).astype(np.int64)
        edge, k = repeat_arange(b_hi - b_lo + 1)
        self._row_of_band, self._table, self._row_count = pad_groups(b_lo[edge] + k, edge, self._num_bands, e)
        self._build_cells(p1, p2, poly, band_m)
        self._build_groups(band_m)

    def _build_groups(self, band_m: float) -> None:
        """Beyond :data:`_GROUP_POLYGONS` polygons, the sub-indices :meth:`contains` ORs together.

        A point outside a group's bounding box (widened by the crossing slack) is outside each of its
        polygons: no edge straddles its y, or every edge that does is crossed, an even number per ring,
        so skipping the group gives the parity the full test gives.
        """
        self._groups: tuple[PolygonIndex, ...] = ()
        self._group_box_m = np.zeros((0, 4))
        if self.num_polygons <= _GROUP_POLYGONS:
            return
        groups = spatial_groups(self.polygons, _GROUP_POLYGONS)
        self._groups = tuple(
            PolygonIndex([self.polygons[i] for i in g], [self.ids[i] for i in g], band_m) for g in groups
        )
        boxes = []
        for g in groups:
            points = np.concatenate([self.polygons[i] for i in g])
            lo, hi = points.min(axis=0), points.max(axis=0)
            slack = SLACK_M + 1e-12 * float(np.abs(points).max())
            boxes.append([lo[0] - slack, lo[1] - slack, hi[0] + slack, hi[1] + slack])
        self._group_box_m = np.array(boxes)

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
        if self.num_polygons > _GROUP_POLYGONS:
            return
        e = poly.size
        bits_dtype = np.dtype(f"uint{max(8, 1 << math.ceil(math.log2(max(self.num_polygons, 1))))}")
        bit = np.left_shift(1, poly).astype(bits_dtype)
        x_lo, x_hi = np.minimum(p1[:, 0], p2[:, 0]), np.maximum(p1[:, 0], p2[:, 0])
        y_lo, y_hi = np.minimum(p1[:, 1], p2[:, 1]), np.maximum(p1[:, 1], p2[:, 1])
        scale = float(np.abs(np.concatenate([p1, p2, np.zeros((1, 2))])).max())
        slack = SLACK_M + 1e-12 * scale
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
        row_of_cell, table, _ = pad_groups(cell, edge[pair], rows * cols, e)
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
        q = as_points(xy_m, "xy_m", "(M, 2)")
        m, n = q.shape[0], self.num_polygons
        if n == 0 or m == 0:
            return np.zeros((m, n), dtype=bool)
        fb = np.floor(np.clip((q[:, 1] - self._y0_m) / self._band_m, -1.0, self._num_bands))
        inside = (fb >= 0) & (fb < self._num_bands)
        row = np.where(inside, self._row_of_band[np.where(inside, fb, 0).astype(np.int64)], 0)
        cand = gather_rows(self._table, self._row_count, row)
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
        one integer rather than a (M, polygons) count table. Beyond 64 polygons, the OR of spatially
        compact groups' answers, each asked only for the points in its bounding box. ``check=False``
        skips validating ``xy_m`` (a float64 (M, 2) array the caller has checked to be finite).
        """
        q = as_points(xy_m, "xy_m", "(M, 2)") if check else xy_m
        if q.shape[0] <= _CONTAINS_BLOCK_POINTS:
            return self._contains(q)
        step = _CONTAINS_BLOCK_POINTS
        return np.concatenate([self._contains(q[i : i + step]) for i in range(0, q.shape[0], step)])

    def _contains(self, q: np.ndarray) -> np.ndarray:
        if self._cell_row is not None:
            return self._crossing_parity(q) != 0
        inside = np.zeros(q.shape[0], dtype=bool)
        box = self._group_box_m[:, :, None]  # one (groups, M) test: a frame's points meet few groups
        px, py = q[:, 0], q[:, 1]
        near = (px >= box[:, 0]) & (px <= box[:, 2]) & (py >= box[:, 1]) & (py <= box[:, 3])
        for g in np.flatnonzero(near.any(axis=1)):
            points = np.flatnonzero(near[g])
            inside[points] |= self._groups[g]._contains(q[points])
        return inside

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


def _interleave_bits(v: np.ndarray) -> np.ndarray:
    """(K,) uint64 values < 2^16 -> their bits spread to the even bit positions (a Z-order half)."""
    v = (v | (v << np.uint64(8))) & np.uint64(0x00FF00FF)
    v = (v | (v << np.uint64(4))) & np.uint64(0x0F0F0F0F)
    v = (v | (v << np.uint64(2))) & np.uint64(0x33333333)
    return (v | (v << np.uint64(1))) & np.uint64(0x55555555)


def spatial_groups(polygons: Sequence[np.ndarray], size: int) -> list[np.ndarray]:
    """Polygon indices in ceil(n / size) groups of at most ``size``, consecutive along a Z-order curve
    of the polygons' bounding-box centres, so that each group covers a compact part of the map.

    Args:
        polygons: (n_i, 2) vertex arrays, m.
        size: Most polygons per group (>= 1).

    Returns:
        int64 index arrays that partition ``range(len(polygons))``.
    """
    if size < 1:
        raise GraphsimInputError(f"size must be >= 1, got {size}")
    if not polygons:
        return []
    centre = np.array([(r.min(axis=0) + r.max(axis=0)) / 2 for r in polygons])
    lo = centre.min(axis=0)
    span = np.maximum(centre.max(axis=0) - lo, np.finfo(np.float64).tiny)
    cell = np.floor((centre - lo) / span * 65535.0).astype(np.uint64)
    code = _interleave_bits(cell[:, 0]) | (_interleave_bits(cell[:, 1]) << np.uint64(1))
    order = np.argsort(code, kind="stable").astype(np.int64)
    return list(np.array_split(order, -(-len(polygons) // size)))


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
