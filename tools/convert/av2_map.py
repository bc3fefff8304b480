"""Argoverse 2 log map archive (``map/log_map_archive_*.json``) -> ``LaneMap``.

Lane centrelines are the midpoints of the left and right boundaries, both resampled to the
same normalised arc lengths (the boundaries run in the direction of traffic); the width is
the mean boundary distance. Successor / predecessor ids outside the archive (the map is cut
to the log's surroundings) are dropped. Crosswalks are the quadrilateral of ``edge1`` and
``edge2`` (the official API's ``[edge1[0], edge1[1], edge2[1], edge2[0]]``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.proto import pb
from graphsim.tools.convert.jsonfile import read_json
from graphsim.tools.convert.lanemap import add_lane, add_polygon


def find_map_file(log_dir: Path) -> Path:
    """The log's single ``map/log_map_archive_*.json``."""
    files = sorted((log_dir / "map").glob("log_map_archive_*.json"))
    if len(files) != 1:
        raise GraphsimInputError(f"{log_dir / 'map'}: expected exactly one log_map_archive_*.json, found {len(files)}")
    return files[0]


def map_frame_id(map_file: Path) -> str:
    """The city frame name in the archive's file name (``..____PIT_city_57819.json`` -> ``PIT_city_57819``)."""
    stem = map_file.stem
    return stem.rsplit("____", 1)[-1] if "____" in stem else stem


def _points(value: Any, where: str) -> np.ndarray:
    try:
        arr = np.array([(float(p["x"]), float(p["y"])) for p in value], dtype=np.float64).reshape(-1, 2)
    except (KeyError, TypeError, ValueError) as exc:
        raise GraphsimInputError(f"{where}: malformed point list: {exc}") from exc
    if not np.isfinite(arr).all():
        raise GraphsimInputError(f"{where}: non-finite coordinates")
    return arr


def _resample_fraction(line: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """Points of a polyline at normalised arc lengths (0 = start, 1 = end)."""
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    if cum[-1] <= 0:
        return np.repeat(line[:1], fractions.size, axis=0)
    s = fractions * cum[-1]
    return np.column_stack([np.interp(s, cum, line[:, 0]), np.interp(s, cum, line[:, 1])])


def centerline_from_boundaries(left: np.ndarray, right: np.ndarray, resolution_m: float) -> tuple[np.ndarray, float]:
    """Centreline and mean width of a lane from its boundaries.

    Args:
        left: (L, 2) left boundary in the direction of traffic, m.
        right: (R, 2) right boundary in the direction of traffic, m.
        resolution_m: Largest point spacing of the centreline, m.

    Returns:
        (N, 2) centreline, and the mean left-right distance, m.
    """
    length = max(
        float(np.linalg.norm(np.diff(left, axis=0), axis=1).sum()),
        float(np.linalg.norm(np.diff(right, axis=0), axis=1).sum()),
    )
    n = max(left.shape[0], right.shape[0], math.ceil(length / resolution_m) + 1)
    fractions = np.linspace(0.0, 1.0, n)
    lft = _resample_fraction(left, fractions)
    rgt = _resample_fraction(right, fractions)
    return 0.5 * (lft + rgt), float(np.linalg.norm(lft - rgt, axis=1).mean())


def read_av2_map(map_file: Path, resolution_m: float = 0.5) -> pb.LaneMap:
    """Read a log map archive.

    Raises:
        GraphsimInputError: Unreadable JSON, a missing layer, or a malformed record (named).
    """
    data = read_json(map_file, "map", "map file not found")
    layers = ("lane_segments", "drivable_areas", "pedestrian_crossings")
    if not isinstance(data, dict) or any(not isinstance(data.get(k), dict) for k in layers):
        raise GraphsimInputError(f"{map_file}: unreadable map: needs JSON objects {', '.join(layers)}")
    lane_map = pb.LaneMap(frame_id=map_frame_id(map_file))
    lane_ids = {str(k) for k in data["lane_segments"]}
    for key, seg in data["lane_segments"].items():
        where = f"{map_file}: lane_segments '{key}'"
        if not isinstance(seg, dict) or "left_lane_boundary" not in seg or "right_lane_boundary" not in seg:
            raise GraphsimInputError(f"{where}: needs left_lane_boundary and right_lane_boundary")
        left = _points(seg["left_lane_boundary"], f"{where} field 'left_lane_boundary'")
        right = _points(seg["right_lane_boundary"], f"{where} field 'right_lane_boundary'")
        if left.shape[0] < 2 or right.shape[0] < 2:
            raise GraphsimInputError(f"{where}: lane boundaries need at least 2 points")
        line, width = centerline_from_boundaries(left, right, resolution_m)
        successors = [str(s) for s in seg.get("successors") or [] if str(s) in lane_ids]
        predecessors = [str(p) for p in seg.get("predecessors") or [] if str(p) in lane_ids]
        add_lane(lane_map, str(key), line, width, successors, predecessors)
    for key, area in data["drivable_areas"].items():
        where = f"{map_file}: drivable_areas '{key}' field 'area_boundary'"
        ring = _points(area.get("area_boundary") if isinstance(area, dict) else None, where)
        if ring.shape[0] > 1 and np.allclose(ring[0], ring[-1]):
            ring = ring[:-1]
        if ring.shape[0] < 3:
            raise GraphsimInputError(f"{where}: fewer than 3 points")
        add_polygon(lane_map.drivable_areas, str(key), ring)
    for key, crossing in data["pedestrian_crossings"].items():
        where = f"{map_file}: pedestrian_crossings '{key}'"
        if not isinstance(crossing, dict):
            raise GraphsimInputError(f"{where}: not a JSON object")
        e1 = _points(crossing.get("edge1"), f"{where} field 'edge1'")
        e2 = _points(crossing.get("edge2"), f"{where} field 'edge2'")
        if e1.shape[0] != 2 or e2.shape[0] != 2:
            raise GraphsimInputError(f"{where}: edge1 and edge2 must have 2 points each")
        add_polygon(lane_map.crosswalks, str(key), np.array([e1[0], e1[1], e2[1], e2[0]]))
    return lane_map
