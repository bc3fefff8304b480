"""Point, segment and polygon-ring arithmetic shared by the lane-map indexes.

Three forms of the point-to-segment distance live here on purpose, each bit-identical to the
others (tested): :func:`seg_dist2` on separate coordinate arrays, :func:`seg_dist2_xy` on
(2, ...) planes, and the column loop of :func:`graphsim.runtime.lanes.corridors.narrow_corridor_arcs`,
which reuses its buffers; they differ only in how many numpy calls a query costs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.tracks import MAX_ABS_COORDINATE_M
from graphsim.runtime.proto import pb

# Padding entries point at a sentinel segment / edge this far away: finite, so no inf - inf = nan
# reaches an argmin, and its squared distance (~1e60) stays far below float64 overflow.
FAR_M = 1e30
# Candidate lists are built with this much slack so that rounding in the cell lookup of a query
# point (~1e-12 m at city-scale coordinates) can never drop a segment or edge it needs.
SLACK_M = 1e-6
# Grids are coarsened to at most this many cells (a stray far-away vertex must not allocate GBs).
MAX_CELLS = 1 << 22
# Brute-force fallbacks work in chunks of about this many point-segment pairs.
CHUNK_PAIRS = 1 << 20


def as_points(xy_m: np.ndarray, name: str, shape: str) -> np.ndarray:
    """Validate a finite point array of the given ``shape`` text, e.g. ``"(M, 2)"``; returns float64."""
    arr = np.asarray(xy_m, dtype=np.float64)
    if arr.ndim != shape.count(",") + 1 or arr.shape[-1] != 2:
        raise GraphsimInputError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise GraphsimInputError(f"{name} contains non-finite coordinates")
    return arr


def ring_array(points: Sequence[pb.Point2], where: str, min_points: int) -> np.ndarray:
    """(n, 2) float64 vertices of a protobuf point list, validated for count and finiteness."""
    if len(points) < min_points:
        raise GraphsimInputError(f"{where}: has {len(points)} points, needs >= {min_points}")
    arr = np.array([(p.x, p.y) for p in points], dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if bad.size:
        raise GraphsimInputError(f"{where}[{bad[0]}] has non-finite coordinates {tuple(arr[bad[0]])}")
    far = np.flatnonzero((np.abs(arr) > MAX_ABS_COORDINATE_M).any(axis=1))
    if far.size:
        raise GraphsimInputError(
            f"{where}[{far[0]}] has coordinates {tuple(arr[far[0]])} beyond the bound of {MAX_ABS_COORDINATE_M:g} m"
        )
    return arr


def polyline_array(line: np.ndarray | Sequence[Sequence[float]], where: str) -> np.ndarray:
    """A read-only (n >= 2, 2) float64 copy of a polyline, m.

    Raises:
        GraphsimInputError: Fewer than 2 points, another shape, or non-finite coordinates, naming ``where``.
    """
    c = np.array(line, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 2 or c.shape[0] < 2:
        raise GraphsimInputError(f"{where}: needs >= 2 points, got shape {c.shape}")
    bad = np.flatnonzero(~np.isfinite(c).all(axis=1))
    if bad.size:
        raise GraphsimInputError(f"{where}[{bad[0]}] has non-finite coordinates {tuple(c[bad[0]])}")
    c.flags.writeable = False
    return c


def seg_dist2(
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
    function or :func:`seg_dist2_xy`, the same operations in the same order), so the grid and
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


def seg_dist2_xy(q: np.ndarray, a: np.ndarray, e: np.ndarray, inv_len2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`seg_dist2` on stacked planes: ``q``, ``a``, ``e`` (2, ...) hold x then y.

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


def grid_shape(lo: np.ndarray, hi: np.ndarray, cell_m: float) -> tuple[float, int, int]:
    """Cell size (coarsened to at most ``MAX_CELLS`` cells) and cell counts covering [lo, hi]."""
    extent = np.maximum(hi - lo, 0.0)
    cell_m = max(cell_m, math.sqrt(float(extent[0] * extent[1]) / MAX_CELLS), float(extent.max()) / MAX_CELLS)
    nx, ny = (int(e // cell_m) + 1 for e in extent)
    return cell_m, nx, ny


def pad_groups(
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


def gather_rows(table: np.ndarray, row_count: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``table[rows]`` cut to the widest of those rows (>= 1 column), so one crowded row elsewhere
    in the map (a big junction) does not widen every query."""
    width = max(int(row_count[rows].max(initial=0)), 1)
    return table[:, :width][rows]
