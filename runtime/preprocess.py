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

from collections.abc import Sequence

import numpy as np

from graphsim.runtime.clustering import cluster_window
from graphsim.runtime.config import (
    AdjacencyNorm,
    DynamicsFrame,
    EdgeWeights,
    ImportanceSign,
    NodeFeatures,
    PreprocessConfig,
    RelativeXY,
    SpeedMode,
    TargetEdgeRule,
)
from graphsim.runtime.errors import GraphsimInputError
from graphsim.runtime.inputs import GraphInputs
from graphsim.runtime.lanes import LaneIndex
from graphsim.runtime.proto import pb
from graphsim.runtime.tracks import Category, Frame, Window, window_from_frames

FEATURES_PER_SECTION = 7
SECTION_TARGET, SECTION_EGO, SECTION_PEDESTRIAN, SECTION_VEHICLE, SECTION_BICYCLE = range(5)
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
    disp_m = np.linalg.norm(xy_m[1:] - xy_m[:-1], axis=-1)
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


def importance_from_along_lane(d_m: np.ndarray, config: PreprocessConfig) -> np.ndarray:
    """B[0, i] from the along-lane distance, d > 0 for approaching objects (Section III-E).

    ``ImportanceSign.PAPER`` is the literal formula; ``FLIPPED`` negates d (NOTES item 7).
    """
    d = config.d_thresh_m
    signed = d_m if config.importance_sign is ImportanceSign.PAPER else -d_m
    return (np.clip(signed, -d, d) + d) / (2 * d)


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
    order = np.argsort(np.asarray(track_ids, dtype=object), kind="stable")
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
        self.lanes.prepare_corridors(self.config.d_thresh_m)
        self.lanes.prepare_corridors(0.0)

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
        is_ped = window.category == Category.PEDESTRIAN
        full = window.present.all(axis=0)
        if targets is None:
            cols = np.flatnonzero(is_ped & full)
            cols = cols[cols > 0]
            return cols[np.argsort(np.asarray(window.track_ids, dtype=object)[cols], kind="stable")]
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
        idx, valid = self._select_nodes(window, tgt)  # (P, N)
        safe = np.where(valid, idx, 0)
        # (P, T, N) layout throughout, so the outputs need no transpose
        present = window.present.T[safe].transpose(0, 2, 1) & valid[:, None, :]
        xy = window.xy_m.transpose(1, 0, 2)[safe].transpose(0, 2, 1, 3)  # (P, T, N, 2)
        rel = xy - xy[:, :, :1, :]
        dist = np.sqrt((rel**2).sum(-1))  # (P, T, N)

        nodes = self._node_features(window, speed, safe, present, rel)
        if cfg.edge_weights is EdgeWeights.IMPORTANCE:
            labels = cluster_window(window.category, window.present, window.xy_m, window.yaw_rad, speed, cfg)
            adj = self._importance_adjacency(window, labels, tgt, safe, present, dist)
        else:
            adj = self._inverse_distance_adjacency(present, dist)
        adj = normalise_adjacency(adj, cfg.adjacency_norm)

        ped_dyn, ego_dyn = self._dynamics(window, tgt)
        tids = window.track_ids
        return GraphInputs(
            target_track_ids=tuple(tids[c] for c in tgt),
            nodes=nodes,
            adjacency=adj,
            node_mask=valid.astype(np.float32),
            ped_dynamics=ped_dyn.astype(np.float32),
            ego_dynamics=ego_dyn.astype(np.float32),
            node_track_ids=tuple(tuple(tids[c] for c in row[v]) for row, v in zip(idx, valid, strict=True)),
        )

    def _select_nodes(self, window: Window, tgt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Node columns per target, (P, N) int64, and their validity mask (P, N) bool."""
        cfg = self.config
        p, u = len(tgt), len(window.track_ids)
        d = np.linalg.norm(window.xy_m[:, None, :, :] - window.xy_m[:, tgt, None, :], axis=-1)  # (T, P, U)
        d = np.where(window.present[:, None, :], d, np.inf).min(axis=0)  # (P, U)
        eligible = _SECTION_OF_CATEGORY[window.category] >= 0
        key = np.where(eligible[None, :] & (d <= cfg.node_radius_m), d, np.inf)
        if cfg.ego_always_node:
            key[:, 0] = -1.0
        key[np.arange(p), tgt] = -2.0
        rank = np.broadcast_to(_track_rank(window.track_ids), (p, u))
        order = np.lexsort((rank, key), axis=-1)
        n = int(min(cfg.max_nodes, np.isfinite(key).sum(axis=1).max()))
        idx = order[:, :n]
        valid = np.isfinite(np.take_along_axis(key, idx, axis=1))
        return idx, valid

    def _node_features(
        self,
        window: Window,
        speed: np.ndarray,
        safe: np.ndarray,
        present: np.ndarray,
        rel: np.ndarray,
    ) -> np.ndarray:
        """(P, T, N, Q) float32 node features (Section III-D); zero where absent or padded."""
        cfg = self.config
        rel_s = scale_relative_xy(rel, cfg).astype(np.float32)
        if cfg.node_features is NodeFeatures.LOCATION:
            return rel_s * present[..., None]
        category = window.category[safe]  # (P, N)
        section = _SECTION_OF_CATEGORY[category].copy()
        section[safe == 0] = SECTION_EGO
        section[:, 0] = SECTION_TARGET
        thr = cfg.speed_threshold_mps
        class_thr = np.array([np.inf, thr.pedestrian, thr.vehicle, thr.bicycle, np.inf])[category]
        spd = speed.T[safe].transpose(0, 2, 1)  # (P, T, N)
        moving = spd >= class_thr[:, None, :]
        size = window.size_m.transpose(1, 0, 2)[safe].transpose(0, 2, 1, 3)  # (P, T, N, 2)
        sc = cfg.scales
        values = np.empty((*present.shape, FEATURES_PER_SECTION), dtype=np.float32)
        values[..., 0] = ~moving
        values[..., 1] = moving
        values[..., 2:4] = rel_s
        values[..., 4] = spd / sc.speed_mps
        values[..., 5] = size[..., 0] / sc.length_m
        values[..., 6] = size[..., 1] / sc.width_m
        values *= present[..., None]
        # sparsify into the object type's section: (P, T, N, 5, 7) -> (P, T, N, 35)
        onehot = (section[:, None, :, None] == np.arange(5)).astype(np.float32)  # (P, 1, N, 5)
        out = values[..., None, :] * onehot[..., None]
        return out.reshape(*present.shape, cfg.num_node_features)

    def _importance_adjacency(
        self,
        window: Window,
        labels: np.ndarray,
        tgt: np.ndarray,
        safe: np.ndarray,
        present: np.ndarray,
        dist: np.ndarray,
    ) -> np.ndarray:
        """(P, T, N, N) float32 A = (1 - B) ⊙ (1 - D) with absent and padded nodes isolated.

        Between non-target nodes A is 1 within a cluster and 0 otherwise; the diagonal is 1.
        """
        cfg = self.config
        n = present.shape[-1]
        # narrow labels: the (P, T, N, N) comparison below is memory-bound
        dtype = np.int16 if len(window.track_ids) + n < np.iinfo(np.int16).max else np.int32
        lab = labels.T[safe].transpose(0, 2, 1).astype(dtype)  # (P, T, N)
        # absent / padded nodes get a label of their own, so they only match themselves
        lab = np.where(present, lab, (-1 - np.arange(n)).astype(dtype))
        adj = (lab[..., :, None] == lab[..., None, :]).astype(np.float32)

        b0 = self._target_importance(window, tgt, safe)  # (P, T, N)
        w0 = (1.0 - b0) * (1.0 - np.minimum(dist, cfg.d_thresh_m) / cfg.d_thresh_m)
        if cfg.target_edge_rule is TargetEdgeRule.CLUSTER:
            w0 = np.where(adj[..., 0, :] > 0, 1.0, w0)
        w0 = np.where(present, w0, 0.0).astype(np.float32)
        w0[..., 0] = 1.0
        adj[..., 0, :] = w0
        adj[..., :, 0] = w0
        return adj

    def _target_importance(self, window: Window, tgt: np.ndarray, safe: np.ndarray) -> np.ndarray:
        """(P, T, N) B[0, i]: along-lane importance on the target's nearest lane (NOTES item 8).

        Only objects on the drivable area are projected (the others get ``off_road_importance``),
        and each (frame, reference lane, object) triple once, however many targets share it.
        """
        cfg = self.config
        t_frames, u = window.present.shape
        p, n = safe.shape
        out = np.full((t_frames, p, n), cfg.off_road_importance)
        target_xy = window.xy_m[:, tgt]  # (T, P, 2)
        lane, _ = self.lanes.nearest_lane(target_xy.reshape(-1, 2), cfg.lane_search_radius_m)
        lane = lane.reshape(t_frames, p)
        on_road = window.present & self.lanes.is_drivable(window.xy_m.reshape(-1, 2)).reshape(t_frames, u)
        node_on_road = on_road[:, safe] & (lane >= 0)[..., None]  # (T, P, N)
        node_on_road[..., 0] = False
        tt, pp, jj = np.nonzero(node_on_road)
        if tt.size == 0:
            return out.transpose(1, 0, 2)
        ll, uu = lane[tt, pp], safe[pp, jj]
        # arc lengths from each reference lane's start: objects on its corridor, targets on the lane
        key, row = np.unique((tt * self.lanes.num_lanes + ll) * u + uu, return_inverse=True)
        key_lane = (key // u) % self.lanes.num_lanes
        key_xy = window.xy_m[key // u // self.lanes.num_lanes, key % u]
        s_obj, _ = self.lanes.project_to_corridor(key_lane, key_xy[:, None, :], cfg.d_thresh_m)
        s_tgt, _ = self.lanes.project_to_corridor(ll, target_xy[tt, pp][:, None, :], 0.0)
        downstream_m = s_obj[row.reshape(-1), 0] - s_tgt[:, 0]
        # approaching (upstream of the target) is positive in the paper's convention
        out[tt, pp, jj] = importance_from_along_lane(-downstream_m, cfg)
        return out.transpose(1, 0, 2)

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
        """(P, T, 4) target and ego [x, y, vx, vy] (Section III-F, NOTES item 9)."""
        cfg = self.config
        ped = window.xy_m[:, tgt].transpose(1, 0, 2)  # (P, T, 2)
        ego = np.broadcast_to(window.xy_m[:, 0][None], ped.shape)
        if cfg.dynamics_frame is DynamicsFrame.GLOBAL:
            origin = np.zeros((len(tgt), 1, 2))
            vscale = cfg.velocity_scale
        else:
            origin = ped[:, -1:, :]
            vscale = cfg.frame_rate_hz
        out = []
        for pos in (ped, ego):
            vel = np.zeros_like(pos)
            vel[:, 1:] = (pos[:, 1:] - pos[:, :-1]) * vscale
            out.append(np.concatenate([pos - origin, vel], axis=-1))
        return out[0], out[1]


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
