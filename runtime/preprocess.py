"""Graph-SIM preprocessing (Sections III-C to III-F): a T-frame window to model inputs.

One call prepares every target pedestrian of a window: clustering runs once per window and is
shared, lane projections for all targets go through one batched query, and the per-target
graphs are padded to a common node count with a mask. The same code runs in training and in
the runtime, so a deployed model sees exactly the inputs it was trained on.

Choices the paper leaves open are fields of :class:`~graphsim.runtime.config.PreprocessConfig`;
the ones made here, in code, are:

- Nodes (NOTES item 11): the target (node 0), the ego (node 1, with ``ego_always_node``), then
  every pedestrian, vehicle or bicycle within ``node_radius_m`` of the target in any frame,
  nearest first (minimum distance over the window, ties broken by track id so input order never
  matters), at most ``max_nodes`` in all. ``OTHER`` objects (static clutter) are not nodes: the
  paper's five feature sections have no place for them.
- Speeds use the window's nominal frame rate (the runtime resamples input onto that grid); an
  object absent in the previous frame has speed 0, like the paper's first frame.
- An object absent in a frame has zero features and is isolated (1 on the diagonal).
"""

from __future__ import annotations

import operator
from collections.abc import Sequence

import numpy as np

from graphsim.runtime.clustering import cluster_window
from graphsim.runtime.config import (
    AdjacencyNorm,
    DynamicsFrame,
    EdgeWeights,
    NodeFeatures,
    PreprocessConfig,
    RelativeXY,
    SpeedMode,
    TargetEdgeRule,
)
from graphsim.runtime.errors import GraphsimInputError
from graphsim.runtime.importance import target_importance
from graphsim.runtime.inputs import GraphInputs
from graphsim.runtime.lanes import LaneIndex
from graphsim.runtime.proto import pb
from graphsim.runtime.tracks import Category, Frame, Window, window_from_frames

FEATURES_PER_SECTION = 7
SECTION_TARGET, SECTION_EGO, SECTION_PEDESTRIAN, SECTION_VEHICLE, SECTION_BICYCLE = range(5)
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
    """Eq. 7 applied to signed x, y offsets from the target (NOTES item 6)."""
    d = config.d_thresh_m
    if config.relative_xy is RelativeXY.SIGNED:
        return np.clip(dxy_m, -d, d) / d
    if config.relative_xy is RelativeXY.UNIT:
        return (np.clip(dxy_m, -d, d) + d) / (2 * d)
    return np.minimum(dxy_m, d) / d


def normalise_adjacency(adj: np.ndarray, norm: AdjacencyNorm) -> np.ndarray:
    """NOTES item 10 on a stack of square matrices (..., N, N); float32 in, float32 out.

    ``SYMMETRIC``: D^-1/2 A D^-1/2 on A as given (Graph-SIM's A has ones on its diagonal).
    ``LAPLACIAN``: I - D^-1/2 A' D^-1/2 with A' = A without self loops, as networkx's
    ``normalized_laplacian_matrix`` (Social-STGCNN); isolated nodes keep their diagonal of A.
    """
    adj = np.asarray(adj, dtype=np.float32)
    if norm is AdjacencyNorm.NONE:
        return adj
    n = adj.shape[-1]
    if norm is AdjacencyNorm.LAPLACIAN:
        eye = np.eye(n, dtype=bool)
        off = np.where(eye, np.float32(0), adj)
        deg = off.sum(-1)
        inv = np.where(deg > 0, 1.0 / np.sqrt(np.where(deg > 0, deg, 1.0)), 0.0).astype(np.float32)
        lap = -off * inv[..., :, None] * inv[..., None, :]
        diag = np.where(deg > 0, 1.0, np.diagonal(adj, axis1=-2, axis2=-1))
        return (lap + eye * diag[..., :, None]).astype(np.float32)
    deg = adj @ np.ones(n, dtype=np.float32)  # a matmul beats sum(-1) on short rows
    inv = np.where(deg > 0, 1.0 / np.sqrt(np.where(deg > 0, deg, 1.0)), 0.0).astype(np.float32)
    out = adj * inv[..., :, None]
    out *= inv[..., None, :]
    return out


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
        self.lanes.prepare_corridors(self.config.d_thresh_m)  # now rather than on the first window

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
            cols = np.flatnonzero(is_ped & full)
            cols = cols[cols > 0]
            return np.array(sorted(cols.tolist(), key=window.track_ids.__getitem__), dtype=np.int64)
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

    def prepare(self, window: Window, targets: Sequence[str] | None = None) -> GraphInputs:
        """Model inputs for the targets of ``window``.

        Args:
            window: Exactly ``config.window_frames`` frames (column 0 the ego).
            targets: Target pedestrian track ids; ``None`` for every pedestrian observed in all
                frames. A window without such pedestrians gives zero targets.

        Returns:
            The padded arrays of :class:`~graphsim.runtime.inputs.GraphInputs`.
        """
        cfg = self.config
        t_frames = cfg.window_frames
        if window.num_frames != t_frames:
            raise GraphsimInputError(f"window has {window.num_frames} frames, the model needs {t_frames}")
        tgt = self.select_targets(window, targets)
        if len(tgt) == 0:
            return _empty_inputs(cfg)

        speed = speeds_mps(window.xy_m, window.present, cfg)
        x_m, y_m = np.moveaxis(window.xy_m, -1, 0).copy()  # contiguous (T, U) planes: fast gathers and broadcasts
        idx, valid = self._select_nodes(window, x_m, y_m, tgt)  # (P, N)
        safe = np.where(valid, idx, 0)
        # (P, T, N) layout throughout, so the outputs need no transpose: every (T, U) array is
        # gathered through one flat index into a C-contiguous block, and x, y are separate planes
        # (a trailing axis of 2 makes every broadcast slow)
        flat = np.arange(t_frames)[:, None] * len(window.track_ids) + safe[:, None, :]  # (P, T, N)
        present = np.take(window.present, flat) & valid[:, None, :]
        rel_x = np.take(x_m, flat)
        rel_x -= rel_x[..., :1]
        rel_y = np.take(y_m, flat)
        rel_y -= rel_y[..., :1]
        dist = np.sqrt(rel_x * rel_x + rel_y * rel_y)  # (P, T, N)

        nodes = self._node_features(window, speed, safe, flat, present, rel_x, rel_y)
        if cfg.edge_weights is EdgeWeights.IMPORTANCE:
            labels = cluster_window(window.category, window.present, window.xy_m, window.yaw_rad, speed, cfg)
            adj = self._importance_adjacency(window, labels, tgt, safe, flat, present, dist)
        else:
            adj = normalise_adjacency(self._inverse_distance_adjacency(present, dist), cfg.adjacency_norm)

        ped_dyn, ego_dyn = self._dynamics(window, tgt)
        tids = window.track_ids
        counts = valid.sum(axis=1).tolist()  # valid is a prefix of each row (invalid keys sort last)
        return GraphInputs(
            target_track_ids=tuple(tids[c] for c in tgt.tolist()),
            nodes=nodes,
            adjacency=adj,
            node_mask=valid.astype(np.float32),
            ped_dynamics=ped_dyn,
            ego_dynamics=ego_dyn,
            node_track_ids=tuple(_pick(tids, row[:k]) for row, k in zip(idx.tolist(), counts, strict=True)),
        )

    def _select_nodes(
        self, window: Window, x: np.ndarray, y: np.ndarray, tgt: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Node columns per target, (P, N) int64, and their validity mask (P, N) bool, from the
        window's (T, U) x and y planes, m."""
        cfg = self.config
        p = len(tgt)
        dx = x[:, None, :] - np.take(x, tgt, axis=1)[:, :, None]
        dy = y[:, None, :] - np.take(y, tgt, axis=1)[:, :, None]
        dx *= dx
        dy *= dy
        dx += dy  # (T, P, U) squared distances, m²
        # sqrt is monotonic and correctly rounded: the root of the minimum is the minimum of the roots
        d = np.sqrt(np.where(window.present[:, None, :], dx, np.inf).min(axis=0))  # (P, U)
        eligible = _SECTION_OF_CATEGORY[window.category] >= 0
        key = np.where(eligible[None, :] & (d <= cfg.node_radius_m), d, np.inf)
        if cfg.ego_always_node:
            key[:, 0] = -1.0
        key[np.arange(p), tgt] = -2.0
        # key, then track id. Equal finite keys (objects at exactly the same distance) are rare, so
        # sort by key alone and redo the sort with the columns in track-id order only if there are any.
        order = np.argsort(key, axis=-1, kind="stable")
        u = key.shape[1]
        sorted_key = np.take(key, order + np.arange(0, p * u, u)[:, None])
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
        flat: np.ndarray,
        present: np.ndarray,
        rel_x: np.ndarray,
        rel_y: np.ndarray,
    ) -> np.ndarray:
        """(P, T, N, Q) float32 node features (Section III-D); zero where absent or padded.

        ``flat`` (P, T, N) indexes the flattened (T, U) arrays; ``rel_x``, ``rel_y`` are offsets
        from the target, m.
        """
        cfg = self.config
        rel_sx = scale_relative_xy(rel_x, cfg).astype(np.float32)
        rel_sy = scale_relative_xy(rel_y, cfg).astype(np.float32)
        if cfg.node_features is NodeFeatures.LOCATION:
            return np.stack([rel_sx, rel_sy], axis=-1) * present[..., None]
        p, t_frames, n = present.shape
        category = window.category[safe]  # (P, N)
        section = _SECTION_OF_CATEGORY[category]
        section[safe == 0] = SECTION_EGO
        section[:, 0] = SECTION_TARGET
        thr = cfg.speed_threshold_mps
        class_thr = np.array([np.inf, thr.pedestrian, thr.vehicle, thr.bicycle, np.inf])[category]
        spd = np.take(speed, flat)  # (P, T, N)
        moving = spd >= class_thr[:, None, :]
        sc = cfg.scales
        # The 7 values as contiguous (P, T, N) planes, zeroed where absent in one product; the
        # float32 casts happen on assignment (exactly what casting each product would give).
        planes = np.empty((FEATURES_PER_SECTION, p, t_frames, n), dtype=np.float32)
        planes[0] = ~moving
        planes[1] = moving
        planes[2] = rel_sx
        planes[3] = rel_sy
        planes[4] = spd / sc.speed_mps
        length_m, width_m = np.moveaxis(window.size_m, -1, 0).copy()  # contiguous (T, U) planes
        planes[5] = np.take(length_m, flat) / sc.length_m
        planes[6] = np.take(width_m, flat) / sc.width_m
        planes *= present
        values = np.ascontiguousarray(planes.transpose(1, 2, 3, 0))  # (P, T, N, 7)
        # sparse: each node's 7 values go into its object type's section of 5, the rest stay 0
        rows = np.arange(p * t_frames * n).reshape(present.shape) * 5 + section[:, None, :]
        out = np.zeros((p * t_frames * n * 5, FEATURES_PER_SECTION), dtype=np.float32)
        out[rows.ravel()] = values.reshape(-1, FEATURES_PER_SECTION)
        return out.reshape(p, t_frames, n, cfg.num_node_features)

    def _importance_adjacency(
        self,
        window: Window,
        labels: np.ndarray,
        tgt: np.ndarray,
        safe: np.ndarray,
        flat: np.ndarray,
        present: np.ndarray,
        dist: np.ndarray,
    ) -> np.ndarray:
        """(P, T, N, N) float32 A = (1 - B) ⊙ (1 - D), absent and padded nodes isolated, normalised
        by ``config.adjacency_norm``.

        Between non-target nodes A is 1 within a cluster and 0 otherwise; the diagonal is 1.
        """
        cfg = self.config
        n = present.shape[-1]
        # absent / padded nodes get a label of their own, so they only match themselves
        lab = np.where(present, np.take(labels, flat), -1 - np.arange(n))  # (P, T, N) in [-N, 2U)
        # narrow labels: the (P, T, N, N) comparison below is memory-bound
        dtype = np.int16 if 2 * len(window.track_ids) + n < _INT16_MAX else np.int32
        narrow = lab.astype(dtype)
        same = narrow[..., :, None] == narrow[..., None, :]  # (P, T, N, N) bool

        b0 = target_importance(self.lanes, window, tgt, safe, flat, dist, cfg)  # (P, T, N)
        w0 = (1.0 - b0) * (1.0 - np.minimum(dist, cfg.d_thresh_m) / cfg.d_thresh_m)
        if cfg.target_edge_rule is TargetEdgeRule.CLUSTER:
            w0 = np.where(same[..., 0, :], 1.0, w0)
        w0 = np.where(present, w0, 0.0).astype(np.float32)
        w0[..., 0] = 1.0
        if cfg.adjacency_norm is not AdjacencyNorm.SYMMETRIC:
            adj = same.astype(np.float32)
            adj[..., 0, :] = w0
            adj[..., :, 0] = w0
            return normalise_adjacency(adj, cfg.adjacency_norm)
        # D^-1/2 A D^-1/2 without materialising A: a non-target row's degree is its cluster size
        # among nodes 1.. (itself included, so >= 1) plus its target edge; the target's is sum(w0).
        p, t_frames = present.shape[:2]
        lo = int(lab.min())
        span = int(lab.max()) - lo + 1
        key = np.arange(p * t_frames).reshape(p, t_frames, 1) * span + (lab - lo)  # (P, T, N)
        size = np.bincount(key[..., 1:].ravel(), minlength=p * t_frames * span)[key]
        deg = size.astype(np.float32) + w0
        deg[..., 0] = w0.sum(-1)
        inv = np.float32(1.0) / np.sqrt(deg)
        # inv_i * inv_j inside a cluster, 0 elsewhere: rows filled with inv_i (a broadcast copy),
        # times inv_j, times the mask, beat multiplying by inv_i broadcast along rows
        out = np.empty((p, t_frames, n, n), dtype=np.float32)
        out[...] = inv[..., :, None]
        out *= inv[..., None, :]
        out *= same.view(np.int8)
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

    def _dynamics(self, window: Window, tgt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P, T, 4) float32 target and ego [x, y, vx, vy] (Section III-F, NOTES item 9)."""
        cfg = self.config
        ped = np.take(window.xy_m, tgt, axis=1)  # (T, P, 2)
        ego = window.xy_m[:, 0]  # (T, 2), the same for every target
        if cfg.dynamics_frame is DynamicsFrame.GLOBAL:
            origin = np.zeros((len(tgt), 2))
            vscale = cfg.velocity_scale
        else:
            origin = ped[-1]  # (P, 2)
            vscale = cfg.frame_rate_hz
        ped_dyn = np.zeros((len(tgt), window.num_frames, 4), dtype=np.float32)  # velocity 0 in the first frame
        ego_dyn = np.zeros_like(ped_dyn)
        # float32 casts on assignment, after the float64 arithmetic
        ped_dyn[..., :2] = (ped - origin).transpose(1, 0, 2)
        ped_dyn[:, 1:, 2:] = ((ped[1:] - ped[:-1]) * vscale).transpose(1, 0, 2)
        ego_dyn[..., :2] = ego - origin[:, None, :]
        ego_dyn[:, 1:, 2:] = (ego[1:] - ego[:-1]) * vscale
        return ped_dyn, ego_dyn


def _pick(items: Sequence[str], indices: list[int]) -> tuple[str, ...]:
    """``tuple(items[i] for i in indices)`` for 1 or more indices, at C speed."""
    if len(indices) == 1:
        return (items[indices[0]],)  # itemgetter of one index returns the item, not a tuple
    return operator.itemgetter(*indices)(items)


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
