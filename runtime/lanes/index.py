"""The lane-map facade :class:`LaneIndex` (see the package docstring for its queries)."""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Sequence

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.lanes.boundaries import OutlineDistance, polygon_edges, union_outline
from graphsim.runtime.lanes.corridors import (
    CorridorTable,
    at_first_min,
    build_corridors,
    narrow_corridor_arcs,
    project,
    stack_tables,
)
from graphsim.runtime.lanes.degenerate import DroppedGeometry, drop_degenerate
from graphsim.runtime.lanes.geometry import CHUNK_PAIRS, SLACK_M, as_points, polyline_array, ring_array, seg_dist2_xy
from graphsim.runtime.lanes.polygons import PolygonIndex
from graphsim.runtime.lanes.references import dangling_message, lane_index_of, lane_successors, linked_lanes
from graphsim.runtime.lanes.segment_grid import SegmentGrid, Segments, grid_levels, grid_nearest
from graphsim.runtime.proto import pb

# Grids with at most this many candidates per cell are queried as one full-width padded block.
PADDED_MAX_WIDTH = 32
# Padded tables at most this wide are gathered whole: cutting them to the rows in use costs more.
PADDED_MIN_WIDTH = 4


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
        search_radius_m: Exactness radius of the nearest-segment grid (see the package docstring).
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
        lines = [
            polyline_array(line, f"lane '{lane_ids[i]}' (lanes[{i}]) field 'centerline'")
            for i, line in enumerate(centerlines_m)
        ]
        width = np.array(widths_m, dtype=np.float64).reshape(n)
        for i in np.flatnonzero(~(np.isfinite(width) & (width >= 0))):
            raise GraphsimInputError(
                f"lane '{lane_ids[i]}' (lanes[{i}]) field 'width' must be finite and >= 0, got {width[i]}"
            )
        self.lane_ids: tuple[str, ...] = tuple(lane_ids)
        self.successors, self.predecessors = linked_lanes(self.lane_ids, successors)
        self.dangling_references: tuple[tuple[str, str, str], ...] = tuple(dangling_references)
        self.drivable_areas = drivable_areas
        self.crosswalks = crosswalks
        self.search_radius_m = float(radius_m)
        self.dropped_geometry = DroppedGeometry()
        self._centerlines = tuple(lines)
        self._segs = Segments.from_centerlines(lines)
        self.lane_width_m = width
        self.lane_length_m = np.bincount(self._segs.lane[:-1], weights=self._segs.len_m[:-1], minlength=n)
        for arr in (self.lane_width_m, self.lane_length_m):
            arr.flags.writeable = False
        half = np.append(width / 2.0, -1.0)[self._segs.lane]  # sentinel lane -1 picks the -1 entry
        self._half_width2 = np.where(half >= 0, half * half, -1.0)
        self._grids = grid_levels(self._segs, float(cell_size_m), self.search_radius_m)
        self._corridor_cache: dict[float, CorridorTable] = {}
        self._stacked_cache: dict[float, CorridorTable] = {}
        self._search_grids: dict[float, SegmentGrid | None] = {}
        self._outline_cache: dict[tuple[str, float], OutlineDistance] = {}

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
        (:func:`graphsim.runtime.lanes.degenerate.drop_degenerate`).

        Raises:
            GraphsimInputError: Naming the lane (or polygon) id and field: an empty or duplicate lane
                id, non-finite coordinates, a negative or non-finite width, and (``strict``) an
                unknown lane reference.
        """
        lane_map, dropped_geometry = drop_degenerate(lane_map)
        if dropped_geometry.total:
            warnings.warn(dropped_geometry.message(), stacklevel=2)
        index_of = lane_index_of(lane_map)
        lines = [
            ring_array(lane.centerline, f"lane '{lane.id}' (lanes[{i}]) field 'centerline'", 2)
            for i, lane in enumerate(lane_map.lanes)
        ]
        succ, dangling = lane_successors(lane_map, index_of, strict)
        if dangling:
            warnings.warn(dangling_message(dangling), stacklevel=2)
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
        q = as_points(xy_m, "xy_m", "(M, 2)")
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
        q = as_points(xy_m, "xy_m", "(M, 2)") if check else xy_m
        if not max_dist_m >= 0:
            raise GraphsimInputError(f"max_dist_m must be >= 0, got {max_dist_m}")
        m = q.shape[0]
        if self.num_lanes == 0 or m == 0:
            return np.full(m, -1, dtype=np.int64), np.full(m, np.nan)
        grid = self._search_grid(max_dist_m)
        if grid is not None and grid.table.shape[1] <= PADDED_MAX_WIDTH:
            # one padded (C, M) block of every candidate's distance, arc length and lane; the rows hold
            # their segments ascending, then the sentinel (~1e60 m² away), so argmin picks as above
            cols = self._segs.planes.take(grid.seg_columns.take(grid.rows(q), axis=1), axis=1)
            d2c, s_c = seg_dist2_xy(q.T[:, None, :], cols[:2], cols[2:4], cols[4])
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
            seg, d2, t = grid_nearest(self._segs, grid, q)
        ok = np.sqrt(d2) <= max_dist_m
        s_m = np.take(self._segs.s0_m, seg) + t * np.take(self._segs.len_m, seg)
        return np.where(ok, np.take(self._segs.lane, seg), -1), np.where(ok, s_m, np.nan)

    def prepare_lane_search(self, max_dist_m: float) -> None:
        """Build the grid of :meth:`nearest_lane_and_arc_m` for ``max_dist_m`` now rather than on first use."""
        self._search_grid(max_dist_m)

    def _search_grid(self, max_dist_m: float) -> SegmentGrid | None:
        """A grid exact up to ``max_dist_m`` (cached), or None where the grid levels answer instead:
        beyond 4x the finest level's radius (the candidate lists, and the build, grow with its
        square) or where it would be about as wide as a brute-force search (as in ``segment_grid.grid_levels``)."""
        if max_dist_m <= self._grids[0].radius_m:
            return self._grids[0]
        key = float(max_dist_m)
        if key not in self._search_grids:
            grid = None
            if key <= 4.0 * self._grids[0].radius_m:
                grid = SegmentGrid.build(self._segs, self._grids[0].cell_m, key)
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
            seg[todo], d2[todo], _ = grid_nearest(self._segs, grid, q[todo])
            if max_dist_m <= grid.radius_m:
                break
            todo = todo[d2[todo] > grid.radius_m**2]
            if not todo.size:
                break
        else:
            seg[todo], d2[todo] = self._segs.brute_nearest(q[todo])
        return seg, d2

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
        q = as_points(xy_m, "xy_m", "(M, 2)")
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
            step = max(1, CHUNK_PAIRS // max(segs.size, 1))
            for i in range(0, rest.size, step):
                q_rest = q[rest[i : i + step]]
                d2, _ = self._segs.dist2(q_rest[:, :1], q_rest[:, 1:], segs[None, :])
                on[rest[i : i + step]] = (d2 <= self._half_width2[segs]).any(axis=1)
        return on

    def in_crosswalk(self, xy_m: np.ndarray) -> np.ndarray:
        """(M, 2) points, m -> (M,) bool: inside any crosswalk polygon (even-odd rule)."""
        return self.crosswalks.contains(xy_m)

    def kerb_distance_m(self, xy_m: np.ndarray, max_dist_m: float, check: bool = True) -> np.ndarray:
        """Distance of each point to the kerb, the outline of the union of the drivable-area polygons.

        On either side of it (on the road or off it; :meth:`is_drivable` tells which). Seams between
        abutting polygons are not kerb (:func:`graphsim.runtime.lanes.boundaries.union_outline`).

        Args:
            xy_m: (M, 2) points, m.
            max_dist_m: Exact up to this distance (finite, > 0); the outline index is built once
                per value (:meth:`prepare_map_context`).
            check: Validate ``xy_m`` (False for a checked finite float64 (M, 2) array).

        Returns:
            (M,) float64, m; ``inf`` beyond ``max_dist_m`` and everywhere on a map without
            drivable-area polygons (its kerb is unknown: the lane-width fallback of
            :meth:`is_drivable` has no outline).
        """
        return self._outline("kerb", max_dist_m).distance_m(xy_m, check)

    def crosswalk_distance_m(self, xy_m: np.ndarray, max_dist_m: float, check: bool = True) -> np.ndarray:
        """Distance of each point to the nearest crosswalk polygon: 0 inside one, else to its outline.

        Args and the ``inf`` rule as for :meth:`kerb_distance_m` (``inf`` everywhere on a map without
        crosswalks).
        """
        q = as_points(xy_m, "xy_m", "(M, 2)") if check else xy_m
        dist = self._outline("crosswalk", max_dist_m).distance_m(q, check=False)
        if self.crosswalks.num_polygons and q.shape[0]:
            # a point inside a polygon is within half its bounding box's smaller side of one of its
            # edges, so only points that near some edge can be inside (usually none of a frame's);
            # a crosswalk wider than twice the exact radius leaves inside points at inf: test all
            reach_m = self._crosswalk_reach_m + SLACK_M
            near = np.flatnonzero(dist <= reach_m) if reach_m < max_dist_m else np.arange(q.shape[0])
            if near.size:
                dist[near[self.crosswalks.contains(q[near], check=False)]] = 0.0
        return dist

    @functools.cached_property
    def _crosswalk_reach_m(self) -> float:
        """The largest half of a crosswalk's smaller bounding-box side, m (0 without crosswalks)."""
        return max((float(np.ptp(r, axis=0).min()) / 2.0 for r in self.crosswalks.polygons), default=0.0)

    def prepare_map_context(self, max_dist_m: float) -> None:
        """Build the outline indexes of :meth:`kerb_distance_m` and :meth:`crosswalk_distance_m` now."""
        self._outline("kerb", max_dist_m)
        self._outline("crosswalk", max_dist_m)

    def _outline(self, which: str, max_dist_m: float) -> OutlineDistance:
        key = (which, float(max_dist_m))
        found = self._outline_cache.get(key)
        if found is None:
            # outside every crosswalk the nearest point of their union is the nearest edge point of
            # any of them (inside, the distance is 0), so crosswalks need no outline pruning
            segments = (
                union_outline(self.drivable_areas) if which == "kerb" else polygon_edges(self.crosswalks.polygons)
            )
            found = self._outline_cache[key] = OutlineDistance(segments, max_dist_m)
        return found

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
            q = as_points(xy_m, "xy_m", "(M, 2)")
            if q.shape[0] != lane.shape[0]:
                raise GraphsimInputError(f"xy_m has {q.shape[0]} rows for {lane.shape[0]} lanes")
        table = self._corridors(reach_m)
        cols = table.by_column
        if cols.shape[1] > PADDED_MIN_WIDTH:  # cut to the widest requested corridor
            width = table.widest(lane)
            if width > PADDED_MIN_WIDTH:  # one (7, C, M) block, in few calls
                block = table.rows(lane, width).transpose(0, 2, 1)
                d2, t = seg_dist2_xy(q.T[:, None, :], block[:2], block[2:4], block[4])
                t *= block[5]
                t += block[6]  # s0 + t * len, as _project computes it
                return at_first_min(d2, t)
            cols = cols[:, :width]
        return narrow_corridor_arcs(cols, lane, q.T)

    def prepare_corridors(self, reach_m: float) -> None:
        """Build the corridor caches for ``reach_m`` now rather than on the first query using them."""
        self._stacked(reach_m)

    def _stacked(self, reach_m: float) -> CorridorTable:
        """The corridors of ``reach_m`` stacked over the lanes themselves (reach 0), cached."""
        key = float(reach_m)
        table = self._stacked_cache.get(key)
        if table is None:
            table = stack_tables(self._corridors(key), self._corridors(0.0), self._segs)
            self._stacked_cache[key] = table
        return table

    def _corridors(self, reach_m: float) -> CorridorTable:
        if not reach_m >= 0:
            raise GraphsimInputError(f"reach_m must be >= 0, got {reach_m}")
        key = float(reach_m)
        table = self._corridor_cache.get(key)
        if table is None:
            table = build_corridors(self._segs, self.successors, self.predecessors, self.lane_length_m, key)
            self._corridor_cache[key] = table
        return table

    def _validated_lanes(self, lane_idx: np.ndarray) -> np.ndarray:
        idx = np.asarray(lane_idx)
        if idx.ndim != 1 or not (idx.dtype.kind in "iu" or idx.size == 0):  # np.issubdtype is slow
            raise GraphsimInputError(f"lane_idx must be a 1-D integer array, got {idx.dtype} {idx.shape}")
        if idx.size and (idx.min() < 0 or idx.max() >= self.num_lanes):
            raise GraphsimInputError(f"lane_idx must lie in [0, {self.num_lanes}), got {idx.min()}..{idx.max()}")
        return idx.astype(np.int64, copy=False)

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
        q = as_points(query_xy_m, "query_xy_m", "(P, K, 2)")
        if q.shape[0] != lane.shape[0]:
            raise GraphsimInputError(f"query_xy_m has {q.shape[0]} rows for {lane.shape[0]} lanes")
        s_m, d2 = project(self._corridors(reach_m), lane, q)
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
        ref = as_points(ref_xy_m, "ref_xy_m", "(P, 2)")
        q = as_points(query_xy_m, "query_xy_m", "(P, K, 2)")
        if not ref.shape[0] == q.shape[0] == lane.shape[0]:
            raise GraphsimInputError(
                f"lane_idx, ref_xy_m and query_xy_m disagree on P: {lane.shape[0]}, {ref.shape[0]}, {q.shape[0]}"
            )
        s_ref, _ = project(self._corridors(0.0), lane, ref[:, None, :])
        s_q, _ = project(self._corridors(reach_m), lane, q)
        return s_q - s_ref
