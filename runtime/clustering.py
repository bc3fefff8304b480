"""Per-frame hierarchical clustering of road users (paper Section III-C "Clustering").

Within every frame: class (pedestrian / vehicle / bicycle) → moving or stationary (speed ≥
class threshold) → DBSCAN with MinPts = 1 (connected components of the graph "distance ≤
eps") → orientation split (moving pedestrians: the facing / approaching rule; vehicle and
bicycle clusters, moving and stationary: 2-means on unit heading vectors).

All T frames are clustered in one call. Category is constant over a window, so each class
is one batched (T, Uc, Uc) block of pairwise tests; DBSCAN and the pedestrian closure are
connected components of the resulting edge lists, and 2-means scores every candidate split
of every cluster at once. The only Python loops run over the 3 classes and a few fixed-point
iterations, never over objects or pairs.

Choices the paper leaves open (``../shared/NOTES.md``):

- Item 2: the ego (column 0) is a vehicle if ``config.ego_in_clustering``, else a singleton.
- Item 4: the pairwise pedestrian rule becomes a partition by ``config.ped_orientation_closure``.
  "Moving away" needs the pair's distance in the previous frame; at t = 0, or when either
  pedestrian is absent at t - 1, the pair counts as not moving away (so it stays together).
- Item 5: 2-means is solved exactly (see :func:`_split_headings`); ``VehicleSplit.KMEANS``
  splits every cluster with two distinct headings, ``ANGLE_THRESHOLD`` only when the two group
  mean directions differ by more than ``config.split_angle_deg``.
- ``Category.OTHER`` objects are never clustered: each is its own singleton.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from graphsim.runtime.config import Clustering, PedOrientationClosure, PreprocessConfig, VehicleSplit
from graphsim.runtime.errors import GraphsimInputError
from graphsim.runtime.tracks import Category

_PEDESTRIAN, _VEHICLE, _BICYCLE = Category.PEDESTRIAN, Category.VEHICLE, Category.BICYCLE

# A cluster whose unit headings have a sum of squares about their mean below this (about
# 1e-6 rad apart) has identical headings and is not split.
_SAME_HEADING_SS = 1e-12


def cluster_window(
    category: np.ndarray,
    present: np.ndarray,
    xy_m: np.ndarray,
    yaw_rad: np.ndarray,
    speed_mps: np.ndarray,
    config: PreprocessConfig,
) -> np.ndarray:
    """Cluster every frame of a window.

    Args:
        category: (U,) int8 :class:`Category` values; column 0 is the ego vehicle.
        present: (T, U) bool, whether each object is observed in frame t.
        xy_m: (T, U, 2) float64 positions, m.
        yaw_rad: (T, U) float64 headings, rad.
        speed_mps: (T, U) float64 speeds, m/s (0 at t = 0).
        config: Thresholds, eps and the clustering options.

    Returns:
        (T, U) int64 cluster ids: two objects share a cluster in frame t iff their ids are
        equal; -1 where absent. Ids are unique within a frame only (they lie in [0, 2U)).

    Raises:
        GraphsimInputError: Arrays whose shapes disagree.
    """
    _check_shapes(category, present, xy_m, yaw_rad, speed_mps)
    t_frames, u_objects = present.shape
    if config.clustering is Clustering.NONE:
        return np.where(present, np.arange(u_objects, dtype=np.int64) * 2, -1)

    # One (T, Uc, Uc) block per class: pairs of different classes are never compared.
    columns = {c: np.flatnonzero(category == c) for c in (_PEDESTRIAN, _VEHICLE, _BICYCLE)}
    if not config.ego_in_clustering:
        columns[_VEHICLE] = columns[_VEHICLE][columns[_VEHICLE] != 0]
    planes_m = np.where(present, xy_m.transpose(2, 0, 1), np.nan)  # (2, T, U); absent: no neighbours
    eps, thr = config.dbscan_eps_m, config.speed_threshold_mps
    # A class with fewer than two objects has no pairs: no block, its objects stay singletons.
    blocks = {
        c: _Block.build(cols, present, planes_m, speed_mps, threshold)
        for c, cols, threshold in (
            (_PEDESTRIAN, columns[_PEDESTRIAN], thr.pedestrian),
            (_VEHICLE, columns[_VEHICLE], thr.vehicle),
            (_BICYCLE, columns[_BICYCLE], thr.bicycle),
        )
        if cols.size >= 2
    }
    ped = blocks.get(_PEDESTRIAN)
    split_peds = config.clustering is Clustering.FULL and ped is not None
    components_closure = config.ped_orientation_closure is PedOrientationClosure.COMPONENTS
    edges = []
    if ped is not None:
        ped_t, ped_i, ped_j = ped.neighbours(eps.pedestrian)
        if split_peds and components_closure:
            keep = ~ped.moving[ped_t, ped_i] | ped.together(ped_t, ped_i, ped_j, yaw_rad)
            ped_t, ped_i, ped_j = ped_t[keep], ped_i[keep], ped_j[keep]
        edges.append(ped.node_edges(ped_t, ped_i, ped_j, u_objects))
    edges += [
        blocks[c].node_edges(*blocks[c].neighbours(e), u_objects)
        for c, e in ((_VEHICLE, eps.vehicle), (_BICYCLE, eps.bicycle))
        if c in blocks
    ]
    frame_offset = np.arange(t_frames)[:, None] * u_objects
    # Graph nodes are t * U + column, so a component's smallest node is a window-unique id.
    nodes = _components(t_frames * u_objects, edges).reshape(t_frames, u_objects)

    if split_peds and not components_closure:  # "together" among all pairs of a DBSCAN cluster
        pair_t, pair_i, pair_j = ped.same_cluster_pairs(nodes)
        keep = ped.together(pair_t, pair_i, pair_j, yaw_rad)
        pair_edges = ped.node_edges(pair_t[keep], pair_i[keep], pair_j[keep], u_objects)
        sub = _components(t_frames * u_objects, [pair_edges]).reshape(t_frames, u_objects)
        moving_t, moving_i = np.nonzero(ped.moving)
        moving_cols = ped.cols[moving_i]
        nodes[moving_t, moving_cols] = sub[moving_t, moving_cols]

    oriented = np.zeros((t_frames, u_objects), dtype=bool)
    oriented[:, np.concatenate([columns[_VEHICLE], columns[_BICYCLE]])] = True
    bit = _split_headings(nodes, oriented & present, yaw_rad, config)
    labels = nodes - frame_offset
    return np.where(present, labels * 2 + bit, -1)


def _check_shapes(
    category: np.ndarray, present: np.ndarray, xy_m: np.ndarray, yaw_rad: np.ndarray, speed_mps: np.ndarray
) -> None:
    if present.ndim != 2:
        raise GraphsimInputError(f"clustering field 'present' must be (T, U), got shape {present.shape}")
    t, u = present.shape
    for name, array, shape in (
        ("category", category, (u,)),
        ("xy_m", xy_m, (t, u, 2)),
        ("yaw_rad", yaw_rad, (t, u)),
        ("speed_mps", speed_mps, (t, u)),
    ):
        if array.shape != shape:
            raise GraphsimInputError(f"clustering field '{name}' has shape {array.shape}, expected {shape}")


@dataclass(frozen=True)
class _Block:
    """One class's objects over the window, for pairwise tests within the class.

    Attributes:
        cols: (Uc,) int64 window columns of the class's objects.
        dist2_m2: (T, Uc, Uc) float64 squared distances, m²; NaN where either is absent.
        moving: (T, Uc) bool, present and speed >= the class threshold.
    """

    cols: np.ndarray
    dist2_m2: np.ndarray
    moving: np.ndarray

    @staticmethod
    def build(
        cols: np.ndarray, present: np.ndarray, planes_m: np.ndarray, speed_mps: np.ndarray, threshold_mps: float
    ) -> _Block:
        """The block of window columns ``cols``; ``planes_m`` (2, T, U) is x, y, NaN where absent."""
        # np.take keeps gathers C-contiguous (a[:, cols] is column-major), which the
        # broadcasts below need to be fast.
        uc = cols.size
        xy = np.take(planes_m, cols, axis=2)  # (2, T, Uc)
        # A repeated copy minus a broadcast row is faster than a 4-D broadcast difference.
        diff = np.repeat(xy, uc, axis=2).reshape(2, planes_m.shape[1], uc, uc)
        diff -= xy[:, :, None, :]
        diff *= diff
        moving = (np.take(speed_mps, cols, axis=1) >= threshold_mps) & np.take(present, cols, axis=1)
        return _Block(cols=cols, dist2_m2=diff[0] + diff[1], moving=moving)

    def neighbours(self, eps_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """DBSCAN neighbour pairs (t, i, j), i < j local indices: same group (moving or
        stationary) and distance <= eps."""
        mask = self.dist2_m2 <= eps_m * eps_m
        mask &= self.moving[:, :, None] == self.moving[:, None, :]
        return self._upper_pairs(mask)

    def _upper_pairs(self, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, i, j) with i < j where the (T, Uc, Uc) ``mask`` holds; ``mask`` is overwritten.

        The lower triangle is masked out before flatnonzero (much faster than a 3-D nonzero), so
        only the pairs kept are split into indices.
        """
        uc = self.cols.size
        mask &= _strict_upper(uc)
        t, ij = np.divmod(np.flatnonzero(mask), uc * uc)
        i, j = np.divmod(ij, uc)
        return t, i, j

    def together(self, t: np.ndarray, i: np.ndarray, j: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
        """The moving-pedestrian rule per pair: facing the same way, or not moving apart.

        Facing the same way: angle between heading vectors < 90°, i.e. cos(yaw_i - yaw_j) > 0.
        Moving apart: the distance grew since t - 1; false at t = 0 (compared with itself) or
        when either was absent at t - 1 (the NaN distance compares false).
        """
        yaw_i, yaw_j = yaw_rad[t, self.cols[i]], yaw_rad[t, self.cols[j]]
        same_facing = np.cos(yaw_i - yaw_j) > 0.0
        apart = self.dist2_m2[t, i, j] > self.dist2_m2[np.maximum(t - 1, 0), i, j]
        return same_facing | ~apart

    def same_cluster_pairs(self, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pairs (t, i, j), i < j, of moving objects that share a cluster in ``labels`` (T, U)."""
        lab = np.take(labels, self.cols, axis=1)
        both_moving = self.moving[:, :, None] & self.moving[:, None, :]
        return self._upper_pairs((lab[:, :, None] == lab[:, None, :]) & both_moving)

    def node_edges(self, t: np.ndarray, i: np.ndarray, j: np.ndarray, u_objects: int) -> tuple[np.ndarray, np.ndarray]:
        """Local pairs as graph edges between node ids t * U + column."""
        return t * u_objects + self.cols[i], t * u_objects + self.cols[j]


@functools.lru_cache(maxsize=64)
def _strict_upper(n: int) -> np.ndarray:
    """(n, n) read-only bool mask of i < j."""
    mask = np.triu(np.ones((n, n), dtype=bool), 1)
    mask.flags.writeable = False
    return mask


def _components(num_nodes: int, edges: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Connected components by min-label hooking with pointer jumping.

    Every label names a node of the same component and never exceeds its own node, so
    hooking a root onto the smaller label across an edge and then jumping to the label's
    label both preserve that; at the fixed point each component carries its smallest node.

    Args:
        num_nodes: Number of nodes.
        edges: (src, dst) int64 node-id arrays to concatenate.

    Returns:
        (num_nodes,) int64: each node's smallest node id in its component.
    """
    if not edges:
        return np.arange(num_nodes, dtype=np.int64)
    src = np.concatenate([e[0] for e in edges])
    dst = np.concatenate([e[1] for e in edges])
    labels = np.arange(num_nodes, dtype=np.int64)
    while True:
        ls, ld = labels[src], labels[dst]
        differ = ls != ld
        if not differ.any():
            return labels
        np.minimum.at(labels, np.maximum(ls, ld)[differ], np.minimum(ls, ld)[differ])
        while True:
            jumped = labels[labels]
            if np.array_equal(jumped, labels):
                break
            labels = jumped


def _split_headings(
    labels: np.ndarray, oriented: np.ndarray, yaw_rad: np.ndarray, config: PreprocessConfig
) -> np.ndarray:
    """Exact 2-means on unit heading vectors of every cluster of oriented objects.

    The optimal 2-means partition is separated by a line (the centroids' bisector), so on
    the unit circle both groups are arcs: in angle order, one of them is a run [a, a + k) that
    does not wrap around and ends before the last member. All such runs (n(n - 1)/2 for a
    cluster of n objects, one per partition) are scored at once with
    prefix sums of the heading vectors: minimising the within-group sum of squares
    n - |S_A|²/k - |S_B|²/(n - k) is maximising |S_A|²/k + |S_B|²/(n - k). Ties go to the
    first run in (start, length) order.

    Args:
        labels: (T, U) int64 DBSCAN cluster ids, unique over the whole window.
        oriented: (T, U) bool, the objects that take part (present vehicles and bicycles).
        yaw_rad: (T, U) float64 headings, rad.
        config: ``vehicle_split`` and ``split_angle_deg``.

    Returns:
        (T, U) int64 0 or 1: which of the two groups; 0 for clusters that are not split.
    """
    bit = np.zeros(labels.size, dtype=np.int64)
    key = labels.ravel()
    counts = np.bincount(key[oriented.ravel()], minlength=key.size)  # members per cluster id
    (obj,) = np.nonzero(oriented.ravel() & (counts[key] >= 2))  # flat (t, u) in clusters of 2+
    if obj.size == 0:
        return bit.reshape(labels.shape)
    theta = np.mod(yaw_rad.ravel()[obj], 2.0 * np.pi)
    order = np.lexsort((theta, key[obj]))
    obj, theta = obj[order], theta[order]
    size = counts[np.flatnonzero(counts >= 2)]  # clusters in the sorted (ascending id) order
    start = np.cumsum(size) - size
    cos, sin = np.cos(theta), np.sin(theta)
    total_x, total_y = np.add.reduceat(cos, start), np.add.reduceat(sin, start)
    # Within-cluster sum of squares n - |S|²/n is 0 only for identical headings.
    splittable = np.flatnonzero(size - (total_x * total_x + total_y * total_y) / size > _SAME_HEADING_SS)
    if splittable.size == 0:
        return bit.reshape(labels.shape)
    s, n = start[splittable], size[splittable]
    total_x, total_y = total_x[splittable], total_y[splittable]
    clusters = np.arange(splittable.size)
    prefix_x, prefix_y = np.zeros(cos.size + 1), np.zeros(cos.size + 1)
    np.cumsum(cos, out=prefix_x[1:])
    np.cumsum(sin, out=prefix_y[1:])

    # One segment of candidates per (cluster, start a), holding the run lengths k = 1..n-1-a:
    # a run ending at the last member, [a, n), is the same partition as [0, a), so every
    # partition is scored exactly once.
    seg_cluster = np.repeat(clusters, n)
    seg_a = np.arange(seg_cluster.size) - np.repeat(np.cumsum(n) - n, n)
    seg_len = n[seg_cluster] - 1 - seg_a
    seg_first = np.cumsum(seg_len) - seg_len
    cand_cluster = np.repeat(seg_cluster, seg_len)
    lo = np.repeat(s[seg_cluster] + seg_a, seg_len)
    k = np.arange(cand_cluster.size) - np.repeat(seg_first, seg_len) + 1
    arc_x, arc_y = prefix_x[lo + k] - prefix_x[lo], prefix_y[lo + k] - prefix_y[lo]
    rest_x, rest_y = total_x[cand_cluster] - arc_x, total_y[cand_cluster] - arc_y
    score = (arc_x * arc_x + arc_y * arc_y) / k + (rest_x * rest_x + rest_y * rest_y) / (n[cand_cluster] - k)
    block = seg_first[np.cumsum(n) - n]  # first candidate of each cluster
    best_score = np.maximum.reduceat(score, block)
    index = np.arange(score.size)
    best = np.minimum.reduceat(np.where(score >= best_score[cand_cluster], index, score.size), block)

    split = clusters
    if config.vehicle_split is VehicleSplit.ANGLE_THRESHOLD:
        ax, ay, bx, by = arc_x[best], arc_y[best], rest_x[best], rest_y[best]
        # A zero mean vector has no direction: atan2(0, 0) = 0 keeps such a cluster whole.
        angle = np.arctan2(np.abs(ax * by - ay * bx), ax * bx + ay * by)
        split = np.flatnonzero(angle > np.deg2rad(config.split_angle_deg))

    # Members of split clusters: those in the best run [a, a + k) get bit 1.
    best_a, best_k = lo[best] - s, k[best]
    member_cluster = np.repeat(split, n[split])
    q = np.arange(member_cluster.size) - np.repeat(np.cumsum(n[split]) - n[split], n[split])
    in_run = (q >= best_a[member_cluster]) & (q < best_a[member_cluster] + best_k[member_cluster])
    bit[obj[s[member_cluster] + q]] = in_run
    return bit.reshape(labels.shape)
