"""Graph-SIM preprocessing (Sections III-C to III-F): a T-frame window to model inputs.

One call prepares every target pedestrian of a window: clustering runs once per window and is
shared, lane projections for all targets go through one batched query, and the per-target
graphs are padded to a common node count with a mask. The same code runs in training and in
the runtime, so a deployed model sees exactly the inputs it was trained on.

Choices the paper leaves open are fields of :class:`~graphsim.runtime.preprocessing.config.PreprocessConfig`;
the ones made here, in code, are:

- Nodes (method.md item 11): the target (node 0), the ego (node 1, with ``ego_always_node``), then
  every pedestrian, vehicle or bicycle within ``node_radius_m`` of the target in any frame,
  nearest first (minimum distance over the window, ties broken by track id so input order never
  matters), at most ``max_nodes`` in all. ``OTHER`` objects (static clutter) are not nodes: the
  paper's five feature sections have no place for them.
- Speeds use the window's nominal frame rate (the runtime resamples input onto that grid); an
  object absent in the previous frame has speed 0, like the paper's first frame.
- An object absent in a frame has zero features and is isolated (1 on the diagonal).
"""

from __future__ import annotations

import enum
import functools
from collections.abc import Sequence

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.lanes import LaneIndex
from graphsim.runtime.preprocessing.clustering import cluster_window
from graphsim.runtime.preprocessing.config import (
    MAP_CONTEXT_COLUMNS,
    AdjacencyNorm,
    DrivingSide,
    DynamicsFrame,
    EdgeWeights,
    NodeFeatures,
    PreprocessConfig,
    RelativeXY,
    SpeedMode,
    TargetEdgeRule,
    TargetMapContext,
    map_context_columns,
)
from graphsim.runtime.preprocessing.frames import frame_angles_rad, rotate_into_frame
from graphsim.runtime.preprocessing.importance import target_importance
from graphsim.runtime.preprocessing.inputs import GraphInputs
from graphsim.runtime.preprocessing.map_context import EGO_PATH_REACH_M, ego_path_context, target_map_context
from graphsim.runtime.preprocessing.motion import is_moving
from graphsim.runtime.preprocessing.tracks import Category, Frame, Window, window_from_frames
from graphsim.runtime.proto import pb

FEATURES_PER_SECTION = 7
# Columns of the three scaled values inside each section (Section III-D; training fits their scales).
COLUMN_SPEED, COLUMN_LENGTH, COLUMN_WIDTH = 4, 5, 6
SECTION_TARGET, SECTION_EGO, SECTION_PEDESTRIAN, SECTION_VEHICLE, SECTION_BICYCLE = range(5)
SECTION_COLUMNS = 5 * FEATURES_PER_SECTION  # the Graph-SIM layout's 35 columns (map context follows)


class FeatureSection(enum.Enum):
    """One of the Graph-SIM layout's five node-feature sections (Section III-D), each
    ``FEATURES_PER_SECTION`` columns [stationary, moving, x, y, speed, length, width]: a node fills
    the section of its role (the target, the ego) or of its class."""

    TARGET = "target"
    EGO = "ego"
    PEDESTRIAN = "pedestrian"
    VEHICLE = "vehicle"
    BICYCLE = "bicycle"

    @property
    def index(self) -> int:
        """Position of the section in the layout (``SECTION_TARGET`` .. ``SECTION_BICYCLE``)."""
        return _SECTION_INDEX[self]

    @property
    def columns(self) -> range:
        """The section's columns of the node features."""
        start = self.index * FEATURES_PER_SECTION
        return range(start, start + FEATURES_PER_SECTION)


_SECTION_INDEX = {
    FeatureSection.TARGET: SECTION_TARGET,
    FeatureSection.EGO: SECTION_EGO,
    FeatureSection.PEDESTRIAN: SECTION_PEDESTRIAN,
    FeatureSection.VEHICLE: SECTION_VEHICLE,
    FeatureSection.BICYCLE: SECTION_BICYCLE,
}
_PEDESTRIAN = int(Category.PEDESTRIAN)
_INT16_MAX = int(np.iinfo(np.int16).max)
_SECTION_OF_CATEGORY = np.array([-1, SECTION_PEDESTRIAN, SECTION_VEHICLE, SECTION_BICYCLE, -1], dtype=np.int64)


def speeds_mps(xy_m: np.ndarray, present: np.ndarray, config: PreprocessConfig) -> np.ndarray:
    """Eq. 1 speeds.

    Args:
        xy_m: (T, U, 2) positions, m.
        present: (T, U) bool.
        config: ``speed_mode`` and ``frame_rate_hz``.

    Returns:
        (T, U) speeds; 0 in the first frame and wherever the previous frame is missing.
        ``SpeedMode.MPS``: displacement × frame rate (m/s); ``PAPER``: displacement / frame rate.
    """
    speed = np.zeros(present.shape)
    step = xy_m[1:] - xy_m[:-1]  # what np.diff computes, on the contiguous array
    dx, dy = step[..., 0], step[..., 1]
    disp_m = np.sqrt(dx * dx + dy * dy)  # what np.linalg.norm computes, without its overhead
    both = present[1:] & present[:-1]
    factor = config.frame_rate_hz if config.speed_mode is SpeedMode.MPS else 1.0 / config.frame_rate_hz
    speed[1:] = np.where(both, disp_m * factor, 0.0)
    return speed


def scale_relative_xy(dxy_m: np.ndarray, config: PreprocessConfig) -> np.ndarray:
    """Eq. 7 applied to signed x, y offsets from the target (method.md item 6)."""
    d = config.d_thresh_m
    if config.relative_xy is RelativeXY.SIGNED:
        return np.minimum(np.maximum(dxy_m, -d), d) / d  # np.clip's values, without its Python wrapper
    if config.relative_xy is RelativeXY.UNIT:
        return (np.minimum(np.maximum(dxy_m, -d), d) + d) / (2 * d)
    return np.minimum(dxy_m, d) / d


def normalise_adjacency(adj: np.ndarray, norm: AdjacencyNorm, widths: np.ndarray | None = None) -> np.ndarray:
    """method.md item 10 on a stack of square matrices (P, ..., N, N); float32 in, float32 out.

    ``SYMMETRIC``: D^-1/2 A D^-1/2 on A as given (Graph-SIM's A has ones on its diagonal).
    ``LAPLACIAN``: I - D^-1/2 A' D^-1/2 with A' = A without self loops, as networkx's
    ``normalized_laplacian_matrix`` (Social-STGCNN); isolated nodes keep their diagonal of A.
    ``widths`` (P,): each target's own node count when the stack is padded wider (see
    :func:`own_width_sums`); ``None``: every target fills the width.
    """
    adj = np.asarray(adj, dtype=np.float32)
    if norm is AdjacencyNorm.NONE:
        return adj
    n = adj.shape[-1]
    if norm is AdjacencyNorm.LAPLACIAN:
        eye = np.eye(n, dtype=bool)
        off = np.where(eye, np.float32(0), adj)
        deg = own_width_sums(off, widths)  # padded rows of A' are 0: their degree is 0 either way
        inv = np.where(deg > 0, 1.0 / np.sqrt(np.where(deg > 0, deg, 1.0)), 0.0).astype(np.float32)
        lap = -off * inv[..., :, None] * inv[..., None, :]
        diag = np.where(deg > 0, 1.0, np.diagonal(adj, axis1=-2, axis2=-1))
        return (lap + eye * diag[..., :, None]).astype(np.float32)
    deg = adj @ np.ones(n, dtype=np.float32)  # a matmul beats sum(-1) on short rows
    for w, sel in _narrower_targets(widths, n):  # real rows over their own width; padded rows keep their 1
        deg[sel, ..., :w] = np.ascontiguousarray(adj[sel, ..., :w, :w]) @ np.ones(w, dtype=np.float32)
    inv = np.where(deg > 0, 1.0 / np.sqrt(np.where(deg > 0, deg, 1.0)), 0.0).astype(np.float32)
    out = adj * inv[..., :, None]
    out *= inv[..., None, :]
    return out


def own_width_sums(x: np.ndarray, widths: np.ndarray | None) -> np.ndarray:
    """(P, ..., N) -> (P, ...) sums over the last axis, target p's over its first ``widths[p]`` entries.

    The entries past a target's own node count are padding (0), yet a float sum's rounding depends
    on how many terms it adds (numpy sums in blocks): summing only a target's own entries gives the
    result its own unpadded call gives, whichever targets share the batch. ``None``: the full width.
    """
    out = x.sum(-1)
    for w, sel in _narrower_targets(widths, x.shape[-1]):
        out[sel] = x[sel, ..., :w].sum(-1)
    return out


def _narrower_targets(widths: np.ndarray | None, n: int) -> list[tuple[int, np.ndarray]]:
    """(width, target indices) of every own width below the padded width ``n``."""
    if widths is None or len(widths) < 2 or (widths == n).all():
        return []
    return [(w, (widths == w).nonzero()[0]) for w in np.unique(widths[widths < n]).tolist()]


def _track_rank(track_ids: Sequence[str]) -> np.ndarray:
    """(U,) rank of each track id in sorted order: an input-order-free tie breaker."""
    # Python's sort of the ids beats an argsort of an object array (ids are unique: no ties)
    order = sorted(range(len(track_ids)), key=track_ids.__getitem__)
    rank = np.empty(len(track_ids), dtype=np.int64)
    rank[order] = np.arange(len(track_ids))
    return rank


class Preprocessor:
    """Prepares Graph-SIM model inputs for the target pedestrians of a window.

    Args:
        lane_map: The lane map; its spatial index is built once here.
        config: Preprocessing parameters.
    """

    def __init__(self, lane_map: pb.LaneMap, config: PreprocessConfig | None = None) -> None:
        self.config = config or PreprocessConfig()
        self.lanes = LaneIndex.from_proto(lane_map)
        # now rather than on the first window
        self.lanes.prepare_corridors(self.config.d_thresh_m)
        self.lanes.prepare_lane_search(self.config.lane_search_radius_m)
        if self.config.target_map_context is not TargetMapContext.NONE:
            self.lanes.prepare_map_context(self.config.d_thresh_m)
        if self.config.target_map_context is TargetMapContext.KERB_CROSSWALK_EGO_PATH:
            self.lanes.prepare_corridors(EGO_PATH_REACH_M)

    def prepare_frames(self, frames: Sequence[Frame], targets: Sequence[str] | None = None) -> GraphInputs:
        """Align ``frames`` (exactly T, in time order) and :meth:`prepare` them."""
        return self.prepare(window_from_frames(frames, min_frames=self.config.window_frames), targets)

    def select_targets(self, window: Window, targets: Sequence[str] | None) -> np.ndarray:
        """Column indices of the target pedestrians.

        ``None`` selects every pedestrian observed in all T frames, in track-id order.

        Raises:
            GraphsimInputError: A requested target is unknown, not a pedestrian, or not observed
                in every frame of the window.
        """
        is_ped = window.category == _PEDESTRIAN  # an int: comparing with the IntEnum member is slower
        full = window.present.all(axis=0)
        if targets is None:
            candidate = is_ped & full
            candidate[0] = False  # the ego is never a target
            cols = candidate.nonzero()[0].tolist()
            return np.array(sorted(cols, key=window.track_ids.__getitem__), dtype=np.int64)
        column = {tid: i for i, tid in enumerate(window.track_ids)}
        out = []
        for tid in targets:
            col = column.get(tid)
            if col is None or col == 0:
                raise GraphsimInputError(f"target track '{tid}' is not in the window")
            if not is_ped[col]:
                raise GraphsimInputError(f"target track '{tid}' is not a pedestrian (category {window.category[col]})")
            if not full[col]:
                raise GraphsimInputError(
                    f"target track '{tid}' is observed in {int(window.present[:, col].sum())} of "
                    f"{window.num_frames} frames; a target needs all of them"
                )
            out.append(col)
        return np.asarray(out, dtype=np.int64)

    def prepare(self, window: Window, targets: Sequence[str] | None = None, own_widths: bool = False) -> GraphInputs:
        """Model inputs for the targets of ``window``.

        Args:
            window: Exactly ``config.window_frames`` frames (column 0 the ego).
            targets: Target pedestrian track ids; ``None`` for every pedestrian observed in all
                frames. A window without such pedestrians gives zero targets.
            own_widths: Sum each target's node degrees over its own node count
                (:func:`own_width_sums`), so that every target's arrays, cut to its node count
                (``GraphInputs.target``), equal its one-target call's bit for bit whoever shares the
                call (the training cache's batched preparation). Off, the padding to the widest
                target can change the last bit of a narrower target's adjacency; the runtime frame
                leaves it off (it costs 6–10 % of a 10–20-target ``prepare``).

        Returns:
            The padded arrays of :class:`~graphsim.runtime.preprocessing.inputs.GraphInputs`.
        """
        cfg = self.config
        t_frames = cfg.window_frames
        if window.num_frames != t_frames:
            raise GraphsimInputError(f"window has {window.num_frames} frames, the model needs {t_frames}")
        tgt = self.select_targets(window, targets)
        if len(tgt) == 0:
            return _empty_inputs(cfg)

        speed = speeds_mps(window.xy_m, window.present, cfg)
        t_frames, u = window.present.shape
        p = len(tgt)
        # Offsets of every object from every target, (2, P, T, U) x and y planes: node selection
        # needs them all, the nodes' offsets and distances are gathered from them.
        planes_m = window.xy_m.transpose(2, 0, 1)  # (2, T, U)
        off = planes_m[:, None] - planes_m.take(tgt, axis=2).transpose(0, 2, 1)[..., None]
        dist2 = off[0] * off[0]
        dist2 += off[1] * off[1]
        idx, valid = self._select_nodes(window, dist2, tgt)  # (P, N)
        safe = np.where(valid, idx, 0)
        # (P, T, N) layout throughout, so the outputs need no transpose: arrays are gathered
        # through one flat index into a C-contiguous block
        flat = np.arange(0, t_frames * u, u)[:, None] + safe[:, None, :]  # into (T, U)
        by_target = flat + np.arange(0, p * t_frames * u, t_frames * u)[:, None, None]  # into (P, T, U)
        # ndarray.take, not np.take: the function's Python wrapper costs as much as a small gather
        present = window.present.take(flat) & valid[:, None, :]
        rel_m = off.reshape(2, -1).take(by_target, axis=1)  # (2, P, T, N)
        dist = np.sqrt(dist2.take(by_target))  # (P, T, N)
        angle = frame_angles_rad(window, tgt, cfg.feature_frame)
        if angle is not None:
            rel_m = rotate_into_frame(rel_m, angle)

        nodes = self._node_features(window, speed, safe, valid, flat, present, rel_m)
        if cfg.target_map_context is not TargetMapContext.NONE:
            target_xy_m = window.xy_m.take(tgt, axis=1).transpose(1, 0, 2)  # (P, T, 2), present throughout
            q0 = cfg.num_layout_features
            nodes[:, :, 0, q0 : q0 + MAP_CONTEXT_COLUMNS] = target_map_context(self.lanes, target_xy_m, cfg.d_thresh_m)
            if cfg.target_map_context is TargetMapContext.KERB_CROSSWALK_EGO_PATH:
                nodes[:, :, 0, q0 + MAP_CONTEXT_COLUMNS : q0 + map_context_columns(cfg.target_map_context)] = (
                    ego_path_context(
                        self.lanes, window.xy_m[:, 0], target_xy_m, cfg.d_thresh_m, cfg.lane_search_radius_m
                    )
                )
        if cfg.driving_side is DrivingSide.LEFT:
            nodes[:, :, 0, -1] = 1.0
        widths = np.count_nonzero(valid, axis=1) if own_widths else None  # real nodes come first
        if cfg.edge_weights is EdgeWeights.IMPORTANCE:
            labels = cluster_window(window.category, window.present, window.xy_m, window.yaw_rad, speed, cfg)
            adj = self._importance_adjacency(window, labels, tgt, safe, flat, present, dist, widths)
        else:
            adj = normalise_adjacency(self._inverse_distance_adjacency(present, dist), cfg.adjacency_norm, widths)

        ped_dyn, ego_dyn = self._dynamics(window, tgt, angle)
        tids = window.track_ids
        return GraphInputs(
            target_track_ids=tuple(tids[c] for c in tgt.tolist()),
            nodes=nodes,
            adjacency=adj,
            node_mask=valid.astype(np.float32),
            ped_dynamics=ped_dyn,
            ego_dynamics=ego_dyn,
            node_columns=np.where(valid, idx, -1),
            window_track_ids=tids,
        )

    def _select_nodes(self, window: Window, dist2: np.ndarray, tgt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Node columns per target, (P, N) int64, and their validity mask (P, N) bool, from the
        squared distances (P, T, U) of every object to every target, m²."""
        cfg = self.config
        p = len(tgt)
        # sqrt is monotonic and correctly rounded: the root of the minimum is the minimum of the roots;
        # inf for objects never present or of no node class
        candidate = window.present & (_SECTION_OF_CATEGORY[window.category] >= 0)  # (T, U)
        d = np.sqrt(dist2.min(axis=1, where=candidate, initial=np.inf))  # (P, U)
        key = np.where(d <= cfg.node_radius_m, d, np.inf)
        if cfg.ego_always_node:
            key[:, 0] = -1.0
        key[np.arange(p), tgt] = -2.0
        # key, then track id. Equal finite keys (objects at exactly the same distance) are rare, so
        # sort by key alone and redo the sort with the columns in track-id order only if there are any.
        order = key.argsort(axis=-1, kind="stable")
        u = key.shape[1]
        sorted_key = key.take(order + np.arange(0, p * u, u)[:, None])
        if ((sorted_key[:, 1:] == sorted_key[:, :-1]) & np.isfinite(sorted_key[:, 1:])).any():
            by_id = np.argsort(_track_rank(window.track_ids))
            order = by_id[np.argsort(key[:, by_id], axis=-1, kind="stable")]
        count = np.isfinite(key).sum(axis=1)  # finite keys sort first
        n = int(min(cfg.max_nodes, count.max()))
        return np.ascontiguousarray(order[:, :n]), np.arange(n) < count[:, None]

    def _node_features(
        self,
        window: Window,
        speed: np.ndarray,
        safe: np.ndarray,
        valid: np.ndarray,
        flat: np.ndarray,
        present: np.ndarray,
        rel_m: np.ndarray,
    ) -> np.ndarray:
        """(P, T, N, Q) float32 node features (Section III-D); zero where absent or padded.

        ``flat`` (P, T, N) indexes the flattened (T, U) arrays; ``rel_m`` (2, P, T, N) holds the x
        and y offsets from the target, m.
        """
        cfg = self.config
        rel_scaled = scale_relative_xy(rel_m, cfg).astype(np.float32)
        rel_scaled *= present
        p, t_frames, n = present.shape
        q = cfg.num_node_features
        if cfg.node_features is NodeFeatures.LOCATION:
            out = np.zeros((p, t_frames, n, q), dtype=np.float32)
            out[..., 0], out[..., 1] = rel_scaled[0], rel_scaled[1]
            return out
        # Everything but x, y depends on the object alone: one gather of per-object rows (with
        # each object's 7 values already in its section) builds all targets' nodes; padded nodes
        # take the zero row after the last object.
        table, section = _object_rows(window, speed, cfg)
        out = table.take(np.where(valid[:, None, :], flat, table.shape[0] - 1), axis=0)  # (P, T, N, Q)
        target = out[:, :, 0]
        target[:, :, :FEATURES_PER_SECTION] = target[:, :, _PEDESTRIAN_COLUMNS]
        target[:, :, _PEDESTRIAN_COLUMNS] = 0.0
        node_section = section[safe]  # (P, N)
        node_section[:, 0] = SECTION_TARGET
        x_at = (
            _row_starts(p * t_frames * n, q).reshape(p, t_frames, n)
            + (node_section * FEATURES_PER_SECTION + 2)[:, None, :]
        )
        flat_out = out.reshape(-1)
        flat_out[x_at] = rel_scaled[0]  # fancy assignment: several times faster than np.put
        x_at += 1
        flat_out[x_at] = rel_scaled[1]
        return out

    def _importance_adjacency(
        self,
        window: Window,
        labels: np.ndarray,
        tgt: np.ndarray,
        safe: np.ndarray,
        flat: np.ndarray,
        present: np.ndarray,
        dist: np.ndarray,
        widths: np.ndarray | None,
    ) -> np.ndarray:
        """(P, T, N, N) float32 A = (1 - B) ⊙ (1 - D), absent and padded nodes isolated, normalised
        by ``config.adjacency_norm``; ``widths`` (P,) each target's own node count, or ``None``.

        Between non-target nodes A is 1 within a cluster and 0 otherwise; the diagonal is 1.
        """
        cfg = self.config
        n = present.shape[-1]
        # absent / padded nodes get a label of their own, so they only match themselves
        lab = np.where(present, labels.take(flat), -1 - np.arange(n))  # (P, T, N) in [-N, 2U)
        # narrow labels: the (P, T, N, N) comparison below is memory-bound
        dtype = np.int16 if 2 * len(window.track_ids) + n < _INT16_MAX else np.int32
        narrow = lab.astype(dtype)
        p, t_frames = present.shape[:2]

        b0 = target_importance(self.lanes, window, tgt, safe, flat, dist, cfg)  # (P, T, N)
        w0 = (1.0 - b0) * (1.0 - np.minimum(dist, cfg.d_thresh_m) / cfg.d_thresh_m)
        if cfg.target_edge_rule is TargetEdgeRule.CLUSTER:
            w0 = np.where(narrow[..., :1] == narrow, 1.0, w0)
        w0 = np.where(present, w0, 0.0).astype(np.float32)
        w0[..., 0] = 1.0
        if cfg.adjacency_norm is not AdjacencyNorm.SYMMETRIC:
            # (P, T, N, N) 1.0 where two nodes share a cluster, the target's row and column w0
            out = np.empty((p, t_frames, n, n), dtype=np.float32)
            np.equal(narrow[..., :, None], narrow[..., None, :], out=out)
            out[..., 0, :] = w0
            out[..., :, 0] = w0
            return normalise_adjacency(out, cfg.adjacency_norm, widths)
        # D^-1/2 A D^-1/2 without materialising A: a non-target row's degree is its cluster size
        # among nodes 1.. (itself included, so >= 1) plus its target edge; the target's is sum(w0).
        span = 2 * len(window.track_ids) + n  # labels lie in [-N, 2U)
        key = np.arange(0, p * t_frames * span, span).reshape(p, t_frames, 1) + (lab + n)  # (P, T, N)
        size = np.bincount(key[..., 1:].ravel(), minlength=p * t_frames * span)[key]
        deg = np.add(size, w0, dtype=np.float32, casting="unsafe")  # size.astype(np.float32) + w0
        deg[..., 0] = own_width_sums(w0, widths)
        inv = np.float32(1.0) / np.sqrt(deg)
        # inv_i * inv_j inside a cluster, 0 elsewhere: the outer product (one float32 product per
        # element, the same in either order) times the bool comparison. einsum's outer product and
        # one scaling beat a float32 comparison scaled twice: each broadcast pass over the short
        # N-element rows costs about as much as the arithmetic, einsum's least.
        out = np.einsum("...i,...j->...ij", inv, inv, order="C")
        out *= np.equal(narrow[..., :, None], narrow[..., None, :])
        # the target's row and column: (w0 * inv_row) * inv_col, the order normalise_adjacency uses
        out[..., 0, :] = (w0 * inv[..., :1]) * inv
        out[..., :, 0] = (w0 * inv) * inv[..., :1]
        return out

    def _inverse_distance_adjacency(self, present: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """(P, T, N, N) float32 Social-STGCNN star graph: 1 / ||l_0 - l_i|| on the target's edges.

        No self loops, except the paper's 1 on the diagonal of absent and padded nodes.
        """
        p, t_frames, n = present.shape
        w = np.where(present & (dist > 0), 1.0 / np.where(dist > 0, dist, 1.0), 0.0).astype(np.float32)
        w[..., 0] = 0.0
        adj = np.zeros((p, t_frames, n, n), dtype=np.float32)
        adj[..., 0, :] = w
        adj[..., :, 0] = w
        diag = np.einsum("...ii->...i", adj)
        diag[...] = ~present
        return adj

    def _dynamics(self, window: Window, tgt: np.ndarray, angle_rad: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """(P, T, 4) float32 target and ego [x, y, vx, vy] (Section III-F, method.md item 9), in map
        axes or, with ``angle_rad`` (P,), in each target's rotated frame.

        Target and ego, positions and velocities, go through one float64 (2T - 1, 2, P, 2) block, so
        the arithmetic is a few whole-array calls (these arrays are tiny: the calls' overhead is the
        cost); :func:`dynamics_reference` is the same, one target at a time, bit for bit.
        """
        cfg = self.config
        t_frames, p = window.num_frames, len(tgt)
        xy = np.empty((t_frames, 2, p, 2))  # (T, target / ego, P, x / y)
        window.xy_m.take(tgt, axis=1, out=xy[:, 0])
        xy[:, 1] = window.xy_m[:, :1]
        if cfg.dynamics_frame is DynamicsFrame.GLOBAL:
            origin, vscale = 0.0, cfg.velocity_scale
        else:
            origin, vscale = xy[-1, 0], cfg.frame_rate_hz  # (P, 2): each target's last position
        block = np.empty((2 * t_frames - 1, 2, p, 2))  # positions (T), then velocities (T - 1)
        np.subtract(xy, origin, out=block[:t_frames])
        velocity = np.subtract(xy[1:], xy[:-1], out=block[t_frames:])
        velocity *= vscale
        if angle_rad is not None:  # rotate in float64, before the float32 cast: (x / y, P, 2T - 1, who) planes
            block = rotate_into_frame(block.transpose(3, 2, 0, 1), angle_rad).transpose(2, 3, 1, 0)
        # float32 casts on assignment; velocity 0 in the first frame
        dyn = np.zeros((2, p, t_frames, 4), dtype=np.float32)
        dyn[..., :2] = block[:t_frames].transpose(1, 2, 0, 3)
        dyn[:, :, 1:, 2:] = block[t_frames:].transpose(1, 2, 0, 3)
        return dyn[0], dyn[1]


def select_nodes_reference(window: Window, tgt: np.ndarray, config: PreprocessConfig) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`Preprocessor._select_nodes` one target and object at a time, sorted by (key, track id)
    in Python (the readable version it is tested against); columns past a target's own count are 0."""
    rows = []
    for col in tgt.tolist():
        keyed = []
        for u, tid in enumerate(window.track_ids):
            seen = window.present[:, u]
            if u == col:
                key = -2.0
            elif u == 0 and config.ego_always_node:
                key = -1.0
            elif _SECTION_OF_CATEGORY[window.category[u]] < 0 or not seen.any():
                continue
            else:
                dxy = window.xy_m[seen, u] - window.xy_m[seen, col]
                key = float(np.sqrt((dxy[:, 0] * dxy[:, 0] + dxy[:, 1] * dxy[:, 1]).min()))
                if not key <= config.node_radius_m:
                    continue
            keyed.append((key, tid, u))
        rows.append([u for _, _, u in sorted(keyed)][: config.max_nodes])
    n = max(map(len, rows))
    idx, valid = np.zeros((len(rows), n), dtype=np.int64), np.zeros((len(rows), n), dtype=bool)
    for p, row in enumerate(rows):
        idx[p, : len(row)], valid[p, : len(row)] = row, True
    return idx, valid


def dynamics_reference(
    window: Window, tgt: np.ndarray, angle_rad: np.ndarray | None, config: PreprocessConfig
) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`Preprocessor._dynamics` one target at a time (the readable version it is tested against)."""
    ped_dyn = np.zeros((len(tgt), window.num_frames, 4), dtype=np.float32)
    ego_dyn = np.zeros_like(ped_dyn)
    relative = config.dynamics_frame is not DynamicsFrame.GLOBAL
    vscale = config.frame_rate_hz if relative else config.velocity_scale
    if angle_rad is not None:
        cos, sin = np.cos(angle_rad), np.sin(angle_rad)
    for k, col in enumerate(tgt.tolist()):
        origin = window.xy_m[-1, col] if relative else 0.0
        for out, xy in ((ped_dyn[k], window.xy_m[:, col]), (ego_dyn[k], window.xy_m[:, 0])):
            pos, vel = xy - origin, (xy[1:] - xy[:-1]) * vscale
            if angle_rad is not None:
                c, s = cos[k], sin[k]
                pos = np.stack([c * pos[:, 0] + s * pos[:, 1], c * pos[:, 1] - s * pos[:, 0]], axis=1)
                vel = np.stack([c * vel[:, 0] + s * vel[:, 1], c * vel[:, 1] - s * vel[:, 0]], axis=1)
            out[:, :2] = pos
            out[1:, 2:] = vel
    return ped_dyn, ego_dyn


_PEDESTRIAN_COLUMNS = slice(FeatureSection.PEDESTRIAN.columns.start, FeatureSection.PEDESTRIAN.columns.stop)


def _object_rows(window: Window, speed: np.ndarray, config: PreprocessConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-object node feature rows, x and y left 0, and each object's section.

    Returns:
        ``(T * U + 1, Q)`` float32 rows, row ``t * U + u`` the object in frame t (0 where absent),
        the last row 0; and ``(U,)`` int64 sections (the ego column ``SECTION_EGO``).
    """
    t_frames, u = window.present.shape
    category = window.category
    thr = config.speed_threshold_mps
    class_thr = np.array([np.inf, thr.pedestrian, thr.vehicle, thr.bicycle, np.inf])[category]
    moving = is_moving(speed, class_thr)
    sc = config.scales
    # the float32 casts happen on assignment, after the float64 arithmetic
    values = np.empty((t_frames, u, FEATURES_PER_SECTION), dtype=np.float32)
    values[..., 0] = ~moving
    values[..., 1] = moving
    values[..., 2:4] = 0.0
    values[..., COLUMN_SPEED] = speed / sc.speed_mps
    values[..., COLUMN_LENGTH] = window.size_m[..., 0] / sc.length_m
    values[..., COLUMN_WIDTH] = window.size_m[..., 1] / sc.width_m
    values *= window.present[..., None]
    section = np.maximum(_SECTION_OF_CATEGORY[category], 0)  # OTHER objects are never nodes
    section[0] = SECTION_EGO
    table = np.zeros((t_frames * u + 1, SECTION_COLUMNS), dtype=np.float32)
    table[:-1].reshape(t_frames, u, 5, FEATURES_PER_SECTION)[:, np.arange(u), section] = values
    if config.num_node_features > SECTION_COLUMNS:  # zero map-context columns, filled on node 0 later
        table = np.pad(table, ((0, 0), (0, config.num_node_features - SECTION_COLUMNS)))
    return table, section


@functools.lru_cache(maxsize=16)
def _row_starts(rows: int, width: int) -> np.ndarray:
    """(rows,) read-only flat offsets of the rows of a (rows, width) array."""
    starts = np.arange(0, rows * width, width)
    starts.flags.writeable = False
    return starts


def _empty_inputs(cfg: PreprocessConfig) -> GraphInputs:
    t, q = cfg.window_frames, cfg.num_node_features
    z = np.zeros
    return GraphInputs(
        target_track_ids=(),
        nodes=z((0, t, 0, q), np.float32),
        adjacency=z((0, t, 0, 0), np.float32),
        node_mask=z((0, 0), np.float32),
        ped_dynamics=z((0, t, 4), np.float32),
        ego_dynamics=z((0, t, 4), np.float32),
    )
