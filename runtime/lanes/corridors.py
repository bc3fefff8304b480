"""Lane corridors: a lane plus its predecessor / successor chains, as padded segment tables."""

from __future__ import annotations

import dataclasses
import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from graphsim.runtime.lanes.geometry import seg_dist2
from graphsim.runtime.lanes.segment_grid import Segments


def stack_tables(first: CorridorTable, second: CorridorTable, segs: Segments) -> CorridorTable:
    """Rows of ``first`` then of ``second`` (lane l of ``second`` is row L + l), padded to one width
    with the sentinel segment (s0 0), as the tables pad their own rows."""
    s = segs.count
    pad = np.array([segs.ax[s], segs.ay[s], segs.ex[s], segs.ey[s], segs.inv_len2[s], segs.len_m[s], 0.0])
    width = max(first.planes.shape[2], second.planes.shape[2])
    planes = np.empty((7, first.planes.shape[1] + second.planes.shape[1], width))
    planes[...] = pad[:, None, None]
    planes[:, : first.planes.shape[1], : first.planes.shape[2]] = first.planes
    planes[:, first.planes.shape[1] :, : second.planes.shape[2]] = second.planes
    return CorridorTable(planes, np.concatenate([first.count, second.count]))


@dataclass(frozen=True)
class CorridorTable:
    """Per reference lane, its corridor's segments as padded (L, C) planes.

    ``planes`` (7, L, C) stacks ``ax, ay, ex, ey, inv_len2, len_m`` of :class:`Segments`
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

    def widest(self, lane: np.ndarray) -> int:
        """Columns of the widest corridor among (P,) lanes (>= 1)."""
        return max(int(self.count[lane].max(initial=0)), 1)

    def rows(self, lane: np.ndarray, width: int) -> np.ndarray:
        """(7, P, width) planes of (P,) lanes' corridors, cut to their first ``width`` columns.

        The lanes' rows first, then the cut: a take from the cut (strided) table would copy all of it
        first, every lane of a city map (several ms a frame).
        """
        return self.planes.take(lane, axis=1)[:, :, :width]


def at_first_min(d2: np.ndarray, values: np.ndarray) -> np.ndarray:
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


def narrow_corridor_arcs(cols: np.ndarray, lane: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(M,) arc lengths of (2, M) points ``q`` on the corridors of ``lane`` (M,), from a table of few
    columns, ``cols`` (7, C, L) as :attr:`CorridorTable.by_column`: :meth:`LaneIndex.corridor_arcs_m`.

    Column by column, with :func:`seg_dist2_xy`'s operations in its order and the first minimum
    kept as :func:`at_first_min` keeps it, so bit-identical to the block; more calls, but the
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


def chain_gaps(start: int, links: Sequence[Sequence[int]], length_m: np.ndarray, reach_m: float) -> dict[int, float]:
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


def corridor_offsets(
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
    ahead = chain_gaps(lane, successors, length_m, reach_m)
    behind = chain_gaps(lane, predecessors, length_m, reach_m)
    offsets = {j: float(length_m[lane]) + g for j, g in ahead.items() if g <= behind.get(j, math.inf)}
    offsets.update({j: -(g + float(length_m[j])) for j, g in behind.items() if g < ahead.get(j, math.inf)})
    return [(lane, 0.0), *sorted(offsets.items())]


def build_corridors(
    segs: Segments,
    successors: Sequence[Sequence[int]],
    predecessors: Sequence[Sequence[int]],
    lane_length_m: np.ndarray,
    reach_m: float,
) -> CorridorTable:
    """Every lane's corridor of ``reach_m`` (:func:`corridor_offsets`) as one padded table."""
    first = np.searchsorted(segs.lane[:-1], np.arange(len(successors)))
    count = np.bincount(segs.lane[:-1], minlength=len(successors))
    per_lane = []
    for lane in range(len(successors)):
        parts = corridor_offsets(lane, successors, predecessors, lane_length_m, reach_m)
        ids = np.concatenate([np.arange(first[j], first[j] + count[j]) for j, _ in parts])
        offsets = np.concatenate([np.full(count[j], off) for j, off in parts])
        per_lane.append((ids, offsets + segs.s0_m[ids]))
    width = max((ids.size for ids, _ in per_lane), default=1)
    seg = np.full((len(successors), width), segs.count, dtype=np.int64)
    s0 = np.zeros((len(successors), width))
    for lane, (ids, s0_m) in enumerate(per_lane):
        seg[lane, : ids.size] = ids
        s0[lane, : ids.size] = s0_m
    count = np.array([ids.size for ids, _ in per_lane], dtype=np.int64)
    planes = np.stack([segs.ax[seg], segs.ay[seg], segs.ex[seg], segs.ey[seg], segs.inv_len2[seg], segs.len_m[seg], s0])
    return CorridorTable(planes, count)


def project(table: CorridorTable, lane: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length and squared distance of (P, K, 2) points projected onto corridors of (P,) lanes."""
    width = table.widest(lane)
    ax, ay, ex, ey, inv_len2, len_m, s0_m = table.rows(lane, width)  # (P, C) each
    d2c, t = seg_dist2(q[:, :, :1], q[:, :, 1:], ax[:, None], ay[:, None], ex[:, None], ey[:, None], inv_len2[:, None])
    col = np.argmin(d2c, axis=2)  # (P, K)
    # flat gathers: take_along_axis builds index grids, which costs more than the projection here
    p, k = col.shape
    pick = np.arange(p * k).reshape(p, k) * width + col
    seg = np.arange(p)[:, None] * width + col
    s_m = np.take(s0_m, seg) + np.take(t, pick) * np.take(len_m, seg)
    return s_m, np.take(d2c, pick)
