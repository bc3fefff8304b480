"""Lane-map geometry for Graph-SIM's relative-importance matrix B (Section III-E, method.md item 8).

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

from graphsim.runtime.lanes.index import LaneIndex
from graphsim.runtime.lanes.polygons import PolygonIndex, point_in_polygons

__all__ = ["LaneIndex", "PolygonIndex", "point_in_polygons"]
