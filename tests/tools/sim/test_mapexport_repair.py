"""The map export's repair of degenerate outlines: kept, repaired (convex hull, per-segment quads) or dropped."""

from __future__ import annotations

import numpy as np

from graphsim.tools.sim.mapexport import MapGeometryCounts, _clean_polygons, convex_hull, self_intersects

BOWTIE = np.array([[0.0, 0.0], [10.0, 10.0], [10.0, 0.0], [0.0, 10.0]])
SQUARE = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])


def test_self_intersection_and_hull():
    assert self_intersects(BOWTIE) and not self_intersects(SQUARE)
    assert not self_intersects(np.array([[0.0, 0.0], [4.0, 0.0], [2.0, 3.0]]))
    hull = convex_hull(np.vstack([BOWTIE, [[5.0, 5.0]]]))
    assert sorted(map(tuple, hull.tolist())) == sorted(map(tuple, SQUARE.tolist()))


def test_clean_polygons_keeps_repairs_and_drops_with_counts():
    counts = MapGeometryCounts()
    (kept,) = _clean_polygons("junction:ok", np.vstack([SQUARE, SQUARE[:1]]), counts)  # closed ring: closing point gone
    assert len(kept.points) == 4 and counts.removed_points == 1
    (hull,) = _clean_polygons("junction:bow", BOWTIE, counts)
    assert hull.id == "junction:bow" and len(hull.points) == 4 and counts.repaired_polygons == 1
    assert _clean_polygons("junction:end", np.array([[0.0, 0.0], [5.0, 0.0]]), counts) == []  # SUMO dead end
    assert _clean_polygons("junction:flat", np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]), counts) == []
    assert counts.dropped_polygons == 2
    # a sharp bend folds an edge outline over itself: one quadrilateral per centreline segment instead
    right = np.array([[0.0, -1.0], [10.0, -1.0], [0.0, 1.5]])
    left = np.array([[0.0, 1.0], [8.0, 1.0], [0.0, 3.0]])
    outline = np.concatenate([right, left[::-1]])
    assert self_intersects(outline)
    quads = np.stack([right[:-1], right[1:], left[1:], left[:-1]], axis=1)
    pieces = _clean_polygons("edge:e", outline, counts, quads)
    assert [p.id for p in pieces] == ["edge:e#0", "edge:e#1"] and counts.repaired_polygons == 2
