"""nuScenes map expansion 1.3 -> ``LaneMap``.

Lanes and lane connectors become centrelines by discretising their ``arcline_path_3``
records (Dubins-like paths: up to three pieces, each straight or an arc of ``radius``, in the
direction of traffic); successors and predecessors come from ``connectivity``; drivable areas
and pedestrian crossings from the node / polygon layers (exterior rings; holes are dropped
because ``graphsim.v1.Polygon`` has none). Each piece is sampled at its closed-form poses, so
the points lie exactly on the path.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.proto import pb
from graphsim.tools.convert.jsonfile import read_json
from graphsim.tools.convert.lanemap import add_lane, add_polygon

REQUIRED_LAYERS = (
    "node",
    "polygon",
    "lane",
    "lane_connector",
    "drivable_area",
    "ped_crossing",
    "connectivity",
    "arcline_path_3",
)
_SIGN = {"L": 1.0, "S": 0.0, "R": -1.0}


@dataclass(frozen=True)
class MapConfig:
    """Map conversion parameters.

    Attributes:
        resolution_m: Largest spacing of centreline points along an arcline piece, m.
        default_lane_width_m: Width of a lane whose polygon is missing, m.
        crop_margin_m: Keep map elements whose bounding box comes within this distance of
            the scene's ego trajectory bounding box, m (city maps are far larger than a scene).
    """

    resolution_m: float = 0.5
    default_lane_width_m: float = 3.5
    crop_margin_m: float = 100.0

    def __post_init__(self) -> None:
        if self.resolution_m <= 0 or self.default_lane_width_m <= 0 or self.crop_margin_m < 0:
            raise GraphsimInputError(f"invalid map config {self}")


def pose_at(start: tuple[float, float, float], curvature: float, length_m: float) -> tuple[float, float, float]:
    """Closed-form pose after driving ``length_m`` at constant curvature from ``start`` (x, y, yaw)."""
    x, y, yaw = start
    if curvature == 0.0:
        return x + length_m * math.cos(yaw), y + length_m * math.sin(yaw), yaw
    yaw1 = yaw + curvature * length_m
    return (
        x + (math.sin(yaw1) - math.sin(yaw)) / curvature,
        y - (math.cos(yaw1) - math.cos(yaw)) / curvature,
        yaw1,
    )


def arcline_points(arcline: dict[str, Any], resolution_m: float, where: str) -> np.ndarray:
    """Discretise one ``arcline_path_3`` record.

    Args:
        arcline: ``{"start_pose": [x, y, yaw], "shape": "LSR", "radius": r, "segment_length": [l0, l1, l2]}``.
        resolution_m: Largest point spacing along each piece, m.
        where: File and record, for errors.

    Returns:
        (N, 2) points from the start pose to the end, in the direction of travel.
    """
    try:
        pose = tuple(float(v) for v in arcline["start_pose"][:3])
        shape = str(arcline["shape"])
        radius = float(arcline["radius"])
        lengths = [float(v) for v in arcline["segment_length"]]
    except (KeyError, TypeError, ValueError) as exc:
        raise GraphsimInputError(f"{where}: malformed arcline_path_3 record: {exc}") from exc
    if len(shape) != 3 or any(c not in _SIGN for c in shape) or len(lengths) != 3 or len(pose) != 3:
        raise GraphsimInputError(
            f"{where}: arcline shape '{shape}' / segment_length {lengths} is not 3 pieces of L/S/R"
        )
    if any(c != "S" for c in shape) and radius <= 0:
        raise GraphsimInputError(f"{where}: arcline radius {radius} must be positive for curved pieces")
    points = [pose[:2]]
    for c, length in zip(shape, lengths, strict=True):
        if length <= 0:
            continue
        curvature = _SIGN[c] / radius if c != "S" else 0.0
        n = max(1, math.ceil(length / resolution_m))
        points.extend(pose_at(pose, curvature, length * i / n)[:2] for i in range(1, n + 1))
        pose = pose_at(pose, curvature, length)
    return np.array(points, dtype=np.float64)


def _ring_area_m2(ring: np.ndarray) -> float:
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def read_map_expansion(path: str | Path) -> dict[str, Any]:
    """Load a map expansion JSON file and check its layers.

    Raises:
        GraphsimInputError: Missing, unreadable, or without a required layer.
    """
    path = Path(path)
    data = read_json(path, "map expansion", "map expansion file not found")
    if not isinstance(data, dict):
        raise GraphsimInputError(f"{path}: map expansion must be a JSON object")
    missing = [layer for layer in REQUIRED_LAYERS if layer not in data]
    if missing:
        raise GraphsimInputError(f"{path}: unreadable map expansion: missing layer(s) {', '.join(missing)}")
    return data


def _bbox_near(points: np.ndarray, bbox: tuple[float, float, float, float] | None) -> bool:
    if bbox is None:
        return True
    x0, y0, x1, y1 = bbox
    lo, hi = points.min(axis=0), points.max(axis=0)
    return bool(lo[0] <= x1 and hi[0] >= x0 and lo[1] <= y1 and hi[1] >= y0)


def _ring(
    nodes: dict[str, tuple[float, float]], polygons: dict[str, Any], polygon_token: str, path: Path, where: str
) -> np.ndarray:
    """(K, 2) exterior ring of a polygon record, m, without a repeated closing node (K >= 3)."""
    poly = polygons.get(polygon_token)
    if poly is None:
        raise GraphsimInputError(f"{path}: {where}: field 'polygon_token' refers to missing polygon '{polygon_token}'")
    pts = []
    for node in poly.get("exterior_node_tokens", []):
        if node not in nodes:
            raise GraphsimInputError(f"{path}: polygon '{polygon_token}': refers to missing node '{node}'")
        pts.append(nodes[node])
    arr = np.array(pts, dtype=np.float64).reshape(-1, 2)
    if arr.shape[0] > 1 and np.allclose(arr[0], arr[-1]):
        arr = arr[:-1]
    if arr.shape[0] < 3:
        raise GraphsimInputError(f"{path}: polygon '{polygon_token}' has fewer than 3 exterior nodes")
    return arr


def _centerline(paths: list[Any], resolution_m: float, where: str) -> np.ndarray:
    """(N, 2) centre line of a lane's arcline paths, m, without repeated points."""
    pieces = [arcline_points(a, resolution_m, where) for a in paths]
    line = np.vstack(pieces)
    step = np.linalg.norm(np.diff(line, axis=0), axis=1)
    return line[np.concatenate([[True], step > 1e-6])]


def _kept_lanes(
    data: dict[str, Any],
    arclines: dict[str, Any],
    ring: Callable[[str, str], np.ndarray],
    path: Path,
    config: MapConfig,
    crop_bbox: tuple[float, float, float, float] | None,
) -> list[tuple[str, np.ndarray, float]]:
    """(token, (N, 2) centre line m, width m) of every lane and lane connector near ``crop_bbox``."""
    kept: list[tuple[str, np.ndarray, float]] = []
    for layer in ("lane", "lane_connector"):
        for record in data[layer]:
            token = record.get("token")
            where = f"{layer} '{token}'"
            paths = arclines.get(token)
            if not paths:
                raise GraphsimInputError(f"{path}: {where}: no arcline_path_3 record")
            line = _centerline(paths, config.resolution_m, f"{path}: arcline_path_3 '{token}'")
            if line.shape[0] < 2 or not _bbox_near(line, crop_bbox):
                continue
            length = float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum())
            polygon_token = record.get("polygon_token")
            width = config.default_lane_width_m
            if polygon_token:
                width = _ring_area_m2(ring(polygon_token, where)) / length
            kept.append((token, line, width))
    return kept


def _add_lanes(lane_map: pb.LaneMap, kept: list[tuple[str, np.ndarray, float]], connectivity: dict[str, Any]) -> None:
    """Add the kept lanes, linked to the kept ones among their successors and predecessors."""
    kept_ids = {token for token, _, _ in kept}
    for token, line, width in kept:
        links = connectivity.get(token, {"incoming": [], "outgoing": []})
        successors = [t for t in links.get("outgoing", []) if t in kept_ids]
        predecessors = [t for t in links.get("incoming", []) if t in kept_ids]
        add_lane(lane_map, token, line, width, successors, predecessors)


def _add_areas(
    lane_map: pb.LaneMap,
    data: dict[str, Any],
    ring: Callable[[str, str], np.ndarray],
    crop_bbox: tuple[float, float, float, float] | None,
) -> None:
    """Add the drivable areas and pedestrian crossings near ``crop_bbox``."""
    for record in data["drivable_area"]:
        for i, polygon_token in enumerate(record.get("polygon_tokens", [])):
            arr = ring(polygon_token, f"drivable_area '{record.get('token')}'")
            if _bbox_near(arr, crop_bbox):
                add_polygon(lane_map.drivable_areas, f"{record.get('token')}:{i}", arr)
    for record in data["ped_crossing"]:
        arr = ring(record.get("polygon_token"), f"ped_crossing '{record.get('token')}'")
        if _bbox_near(arr, crop_bbox):
            add_polygon(lane_map.crosswalks, record["token"], arr)


def lane_map_from_expansion(
    data: dict[str, Any],
    path: Path,
    frame_id: str,
    config: MapConfig,
    crop_bbox: tuple[float, float, float, float] | None = None,
) -> pb.LaneMap:
    """Build the lane map of a map expansion (cropped to ``crop_bbox`` when given).

    Args:
        data: The parsed file (:func:`read_map_expansion`).
        path: The file, for error messages.
        frame_id: Map frame name written into the ``LaneMap``.
        config: Discretisation parameters.
        crop_bbox: (x_min, y_min, x_max, y_max) in m, already including any margin.

    Raises:
        GraphsimInputError: A dangling node / polygon / arcline reference, naming the record.
    """
    try:
        nodes = {n["token"]: (float(n["x"]), float(n["y"])) for n in data["node"]}
        polygons = {p["token"]: p for p in data["polygon"]}
    except (KeyError, TypeError, ValueError) as exc:
        raise GraphsimInputError(f"{path}: unreadable node/polygon layer: {exc}") from exc

    def ring(polygon_token: str, where: str) -> np.ndarray:
        return _ring(nodes, polygons, polygon_token, path, where)

    lane_map = pb.LaneMap(frame_id=frame_id)
    arclines = data["arcline_path_3"]
    connectivity = data["connectivity"]
    _add_lanes(lane_map, _kept_lanes(data, arclines, ring, path, config, crop_bbox), connectivity)
    _add_areas(lane_map, data, ring, crop_bbox)
    return lane_map
