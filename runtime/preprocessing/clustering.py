"""Per-frame hierarchical clustering of road users (paper Section III-C "Clustering").

Within every frame: class (pedestrian / vehicle / bicycle) → moving or stationary (speed ≥
class threshold) → DBSCAN with MinPts = 1 (connected components of the graph "distance ≤
eps") → orientation split (moving pedestrians: the facing / approaching rule; vehicle and
bicycle clusters, moving and stationary: 2-means on unit heading vectors).

All T frames are clustered in one call, on the flat list of clustered objects (present, of a
clustered class) in (frame, column) order. Neighbour candidates come from one sort: objects
sorted by (frame, class, moving, s), s a position along a sweep direction, meet only objects
of their own group whose s lies within eps, and only those candidate pairs get the exact
test ``dx² + dy² <= eps²``. DBSCAN and the pedestrian closure are connected components of
the resulting edge lists, and 2-means scores every candidate split of every cluster at once.
The only Python loops run over a few fixed-point iterations, never over objects or pairs.

Choices the paper leaves open (``docs/method.md``):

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

import math

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.common.ragged import repeat_arange
from graphsim.runtime.preprocessing.config import Clustering, PedOrientationClosure, PreprocessConfig, VehicleSplit
from graphsim.runtime.preprocessing.motion import is_moving
from graphsim.runtime.preprocessing.tracks import Category

# plain ints: comparing an array with an IntEnum member goes through slow Python-level conversion
_PEDESTRIAN, _VEHICLE, _BICYCLE = int(Category.PEDESTRIAN), int(Category.VEHICLE), int(Category.BICYCLE)

# A cluster whose unit headings have a sum of squares about their mean below this (about
# 1e-6 rad apart) has identical headings and is not split.
_SAME_HEADING_SS = 1e-12
_TWO_PI = 2.0 * np.pi

# An object's group is 2 * class + moving (classes pedestrian 0, vehicle 1, bicycle 2); objects
# of different groups never pair. The stationary group 2 * class of each Category value; -1:
# never clustered.
_GROUPS = 6
_STATIONARY_GROUP_OF_CATEGORY = np.full(max(Category) + 1, -1, dtype=np.int64)
_STATIONARY_GROUP_OF_CATEGORY[[_PEDESTRIAN, _VEHICLE, _BICYCLE]] = [0, 2, 4]
_MOVING_PEDESTRIAN = 1
_FIRST_ORIENTED_GROUP = 2  # vehicles and bicycles
# Slack of the candidate search, relative to the sort keys' magnitude: far above their rounding
# error, so no pair within eps is missed (candidates farther away fail the exact test).
_KEY_SLACK = 1e-9
_INT16_MAX = np.iinfo(np.int16).max
# A shared read-only 0, 1, 2, ...: slicing it costs a fraction of np.arange (see _index).
_INDEX = np.arange(1 << 15)
_INDEX.flags.writeable = False
_TABLES_OF_LAST_CONFIG: tuple = (None, ())

# Numpy's Python-level wrappers (np.take, np.flatnonzero, np.searchsorted, ...) cost about a
# microsecond each on these small arrays, several times the work: the code below uses
# indexing, array methods and ufuncs instead.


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
        xy_m: (T, U, 2) float64 positions, m; finite where present.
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
    u_objects = present.shape[1]
    labels = np.where(present, _index(0, 2 * u_objects)[::2], -1)  # singletons
    if config.clustering is Clustering.NONE:
        return labels
    stationary = _STATIONARY_GROUP_OF_CATEGORY[category]  # a fancy-indexed copy: the table is kept
    if not config.ego_in_clustering:
        stationary[0] = -1
    # The clustered objects in (frame, column) order; below they are numbered 0..n-1.
    frame, col = (present & (stationary >= 0)).nonzero()
    if frame.size < 2:
        return labels
    node = frame * u_objects + col  # flat t * U + column, ascending
    # positions as complex x + iy (a view): one gather and one subtraction per pair give dx, dy
    z_flat_m = np.ascontiguousarray(xy_m, dtype=np.float64).reshape(-1).view(np.complex128)
    present_flat, yaw_flat = present.ravel(), yaw_rad.ravel()
    stationary = stationary[col]
    eps_m, eps2_m2, threshold_mps, max_eps_m = _group_tables(config)
    group = stationary + is_moving(speed_mps.ravel()[node], threshold_mps[stationary])
    a, b, dist2_m2 = _neighbours(frame * _GROUPS + group, z_flat_m[node], group, eps_m, eps2_m2, max_eps_m)

    split_peds = config.clustering is Clustering.FULL
    components_closure = config.ped_orientation_closure is PedOrientationClosure.COMPONENTS
    if split_peds and components_closure:
        # neighbours share their group, so one moving pedestrian makes a moving-pedestrian pair
        ped = (group[a] == _MOVING_PEDESTRIAN).nonzero()[0]
        if ped.size:
            together = _together(node[a[ped]], node[b[ped]], dist2_m2[ped], u_objects, present_flat, z_flat_m, yaw_flat)
            apart = ped[~together]
            b[apart] = a[apart]  # a self-loop: no edge
    # Objects are numbered in (frame, column) order, so a component's smallest member is its
    # frame's smallest column.
    comp = _components(node.size, a, b)

    if split_peds and not components_closure:  # "together" among all pairs of a DBSCAN cluster
        moving = (group == _MOVING_PEDESTRIAN).nonzero()[0]
        if moving.size >= 2:
            moving = moving[comp[moving].argsort(kind="stable")]  # by cluster, then number
            cluster = comp[moving]
            first, second = _forward_pairs(cluster.searchsorted(cluster, side="right"))
            pa, pb = moving[first], moving[second]
            na, nb = node[pa], node[pb]
            keep = _together(na, nb, _sq_abs(z_flat_m[na] - z_flat_m[nb]), u_objects, present_flat, z_flat_m, yaw_flat)
            comp[moving] = _components(node.size, pa[keep], pb[keep])[moving]

    value = 2 * col[comp]
    members, bit = _split_headings(comp, group >= _FIRST_ORIENTED_GROUP, yaw_flat[node], config)
    value[members] += bit
    labels.put(node, value)  # flat C-order indices, whatever the layout of labels
    return labels


def _check_shapes(
    category: np.ndarray, present: np.ndarray, xy_m: np.ndarray, yaw_rad: np.ndarray, speed_mps: np.ndarray
) -> None:
    if present.ndim != 2:
        raise GraphsimInputError(f"clustering field 'present' must be (T, U), got shape {present.shape}")
    t, u = present.shape
    if category.shape == (u,) and xy_m.shape == (t, u, 2) and yaw_rad.shape == speed_mps.shape == (t, u):
        return
    for name, array, shape in (
        ("category", category, (u,)),
        ("xy_m", xy_m, (t, u, 2)),
        ("yaw_rad", yaw_rad, (t, u)),
        ("speed_mps", speed_mps, (t, u)),
    ):
        if array.shape != shape:
            raise GraphsimInputError(f"clustering field '{name}' has shape {array.shape}, expected {shape}")


def _group_tables(config: PreprocessConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Per group (6,) read-only float64 eps (m), eps² (m²), speed thresholds (m/s); the largest eps.

    Kept for the last config seen, found by identity: hashing the thresholds on every call
    would cost more than the rest of the setup. Configs are frozen, so the tables stay valid.
    """
    global _TABLES_OF_LAST_CONFIG
    last_config, tables = _TABLES_OF_LAST_CONFIG
    if last_config is not config:
        eps, threshold = config.dbscan_eps_m, config.speed_threshold_mps
        eps_m = np.array([eps.pedestrian, eps.vehicle, eps.bicycle]).repeat(2)
        tables = (
            eps_m,
            eps_m * eps_m,
            np.array([threshold.pedestrian, threshold.vehicle, threshold.bicycle]).repeat(2),
        )
        for table in tables:
            table.flags.writeable = False
        tables += (float(eps_m.max()),)
        _TABLES_OF_LAST_CONFIG = (config, tables)
    return tables


def _neighbours(
    segment: np.ndarray,
    z_m: np.ndarray,
    group: np.ndarray,
    eps_m: np.ndarray,
    eps2_m2: np.ndarray,
    max_eps_m: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """DBSCAN neighbour pairs: objects of one segment (frame and group) within their class's eps.

    Sorted by the key segment * stride + s, with s = 0.8 x + 0.6 y the position along a unit
    sweep direction, an object's candidates are the objects after it up to key + eps + slack:
    every pair of a segment within eps is among them exactly once (|Δs| <= |Δxy|), and the exact
    test is the same float64 ``dx * dx + dy * dy <= eps²`` as a dense pairwise one. Sweeping at an
    angle to both axes gives about a third fewer candidates than sweeping along x where road
    users line up on lanes parallel to the axes. The slack (1e-9 of the largest key and
    coordinate) covers the rounding of s and of the keys (a few ulps of them), and it stays far
    below stride - span - eps (for fewer than 10^8 segments), so no candidate is of another segment.

    Args:
        segment: (n,) int64 frame * groups + group of each object.
        z_m: (n,) complex128 positions x + iy, m.
        group: (n,) int64 group of each object.
        eps_m: (6,) float64 eps per group, m.
        eps2_m2: (6,) float64 its square, m².
        max_eps_m: The largest eps, m.

    Returns:
        a, b: (pairs,) int64 object indices of the neighbour pairs, a < b (pairs in no particular order).
        dist2_m2: (pairs,) float64 their squared distances, m².
    """
    sweep_m = z_m.real * 0.8
    sweep_m += z_m.imag * 0.6
    lo_m, hi_m = float(sweep_m.min()), float(sweep_m.max())
    stride_m = 2.0 * (hi_m - lo_m + max_eps_m) + 1.0  # segment s's keys lie in s * stride + [lo, hi]
    key = segment * stride_m
    key += sweep_m
    order = key.argsort()
    key, group, z_m = key[order], group[order], z_m[order]
    slack_m = _KEY_SLACK * (abs(float(key[0])) + abs(float(key[-1])) + abs(lo_m) + abs(hi_m) + max_eps_m)
    first, second = _forward_pairs(key.searchsorted(key + (eps_m[group] + slack_m), side="right"))
    dist2_m2 = _sq_abs(z_m[first] - z_m[second])
    near = (dist2_m2 <= eps2_m2[group][first]).nonzero()[0]
    a, b = order[first[near]], order[second[near]]
    return np.minimum(a, b), np.maximum(a, b), dist2_m2[near]


def _forward_pairs(reach: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All (p, q) with p < q < reach[p], p ascending, then q, for (n,) int64 ``reach`` > index."""
    first, rank = repeat_arange(reach - _index(1, reach.size + 1))
    rank += first  # q = p + 1 + (rank among p's pairs)
    rank += 1
    return first, rank


def _index(start: int, stop: int) -> np.ndarray:
    """(stop - start,) int64 start, start + 1, ..., stop - 1, read-only."""
    return _INDEX[start:stop] if stop <= _INDEX.size else np.arange(start, stop)


def _sq_abs(z: np.ndarray) -> np.ndarray:
    """|z|² as x * x + y * y of complex128 z = x + iy (a complex product could fuse or reorder)."""
    square = z.real * z.real
    square += z.imag * z.imag
    return square


def _together(
    node_a: np.ndarray,
    node_b: np.ndarray,
    dist2_m2: np.ndarray,
    u_objects: int,
    present_flat: np.ndarray,
    z_flat_m: np.ndarray,
    yaw_flat_rad: np.ndarray,
) -> np.ndarray:
    """The moving-pedestrian rule per pair: facing the same way, or not moving apart.

    Facing the same way: angle between heading vectors < 90°, i.e. cos(yaw_i - yaw_j) > 0 for
    the pair's columns i < j. Moving apart: the distance grew since t - 1; false at t = 0 or
    when either was absent at t - 1.

    Args:
        node_a: (pairs,) int64 flat t * U + column of one pedestrian of each pair.
        node_b: (pairs,) int64 the other one, in the same frame: node_a < node_b.
        dist2_m2: (pairs,) float64 their squared distance now, m².
        u_objects: U.
        present_flat: (T * U,) bool.
        z_flat_m: (T * U,) complex128 positions x + iy, m.
        yaw_flat_rad: (T * U,) float64 headings, rad.

    Returns:
        (pairs,) bool.
    """
    same_facing = np.cos(yaw_flat_rad[node_a] - yaw_flat_rad[node_b]) > 0.0
    lo, hi = node_a - u_objects, node_b - u_objects  # at t - 1; at t = 0 the index wraps and is masked
    seen = (lo >= 0) & present_flat[lo] & present_flat[hi]
    apart = seen & (dist2_m2 > _sq_abs(z_flat_m[lo] - z_flat_m[hi]))
    return same_facing | ~apart


def _components(num_nodes: int, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Connected components by min-label hooking with pointer jumping.

    Every label names a node of the same component and never exceeds its own node, and
    labels only decrease: hooking a label onto the smaller label across an edge and jumping
    to the label's label both preserve that, so the loop ends, and at the fixed point (every
    edge's ends share a label that is its own label) each component carries its smallest node.

    Args:
        num_nodes: Number of nodes.
        lo: (edges,) int64 node ids.
        hi: (edges,) int64 node ids, lo <= hi.

    Returns:
        (num_nodes,) int64: each node's smallest node id in its component.
    """
    labels = np.arange(num_nodes)
    if lo.size == 0:
        return labels
    np.minimum.at(labels, hi, lo)
    while True:
        labels = labels[labels]
        labels = labels[labels]  # two jumps per edge check: the trees are shallow
        label_lo, label_hi = labels[lo], labels[hi]
        if (label_lo == label_hi).all():
            jumped = labels[labels]
            if (jumped == labels).all():
                return labels
            labels = jumped
        else:
            np.minimum.at(labels, np.maximum(label_lo, label_hi), np.minimum(label_lo, label_hi))


def _split_headings(
    labels: np.ndarray, oriented: np.ndarray, yaw_rad: np.ndarray, config: PreprocessConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Exact 2-means on unit heading vectors of every cluster of oriented objects.

    The optimal 2-means partition is separated by a line (the centroids' bisector), so on
    the unit circle both groups are arcs: in angle order, one of them is a run [a, a + k) that
    does not wrap around and ends before the last member. All such runs (n(n - 1)/2 for a
    cluster of n objects, one per partition) are scored at once with
    prefix sums of the heading vectors: minimising the within-group sum of squares
    n - |S_A|²/k - |S_B|²/(n - k) is maximising |S_A|²/k + |S_B|²/(n - k). Ties go to the
    first run in (start, length) order. Runs only start and end between distinct headings (an
    optimal partition never separates equal vectors), so m distinct headings give m(m - 1)/2
    candidates: vehicles on the same lanes share headings exactly.

    Args:
        labels: (n,) int64 cluster ids of objects, in [0, n).
        oriented: (n,) bool, the objects that take part (vehicles and bicycles).
        yaw_rad: (n,) float64 headings, rad.
        config: ``vehicle_split`` and ``split_angle_deg``.

    Returns:
        members: (k,) int64 the objects in clusters of two or more; the others' bit is 0.
        bit: (k,) int64 0 or 1, which of the two groups each is in; 0 for clusters not split.
    """
    counts = np.bincount(labels[oriented], minlength=labels.size)  # members per cluster id
    obj = (oriented & (counts[labels] >= 2)).nonzero()[0]  # objects in clusters of 2+
    if obj.size == 0:
        return obj, obj
    obj, theta = _by_cluster_and_heading(obj, labels[obj], yaw_rad[obj], labels.size)
    size = counts[counts >= 2]  # clusters in the sorted (ascending id) order
    start = size.cumsum()
    start -= size
    # Heading vectors as complex cos + i sin after a zero: their prefix sums are the sums of the
    # members before each sorted position. Complex sums and differences are those of the real
    # and imaginary parts, so every sum is the same float64 as with separate x and y arrays.
    unit = np.zeros(obj.size + 1, dtype=np.complex128)
    np.cos(theta, out=unit.real[1:])
    np.sin(theta, out=unit.imag[1:])
    # reduced along the rows of the (x, y) pairs: the same pairwise sums as of each part alone (a
    # complex reduction would pair the terms differently)
    total = np.add.reduceat(unit[1:].view(np.float64).reshape(-1, 2), start, axis=0).view(np.complex128).ravel()
    # Runs start and end only between distinct headings: an optimal 2-means partition never
    # separates two identical vectors (moving either one to the other's group would lower the
    # sum of squares), so runs cutting a set of equal headings can be left out. A "unit" is a
    # maximal set of equal headings of one cluster, starting at a sorted position in unit_pos.
    new_unit = np.empty(obj.size, dtype=bool)
    np.not_equal(theta[1:], theta[:-1], out=new_unit[1:])
    new_unit[start] = True
    units = np.add.reduceat(new_unit, start, dtype=np.int64)
    # Within-cluster sum of squares n - |S|²/n is 0 only for identical headings (a cluster of
    # one unit has no candidate runs below, whatever its rounded sum of squares).
    splittable = size - _sq_abs(total) / size > _SAME_HEADING_SS
    if not splittable.any():
        return obj, np.zeros(obj.size, dtype=np.int64)
    unit_pos = new_unit.nonzero()[0]
    prefix = unit.cumsum()
    if units.max() <= 2:
        # The common case of at most two distinct headings per cluster: a splittable cluster
        # has the one candidate run [first member, second heading), which is its best.
        two = splittable & (units == 2)
        lo, hi = start[two], unit_pos[units.cumsum()[two] - 1]
        arc = prefix[hi] - prefix[lo]
        if config.vehicle_split is VehicleSplit.ANGLE_THRESHOLD:
            wide = _wide_apart(arc, total[two] - arc, config.split_angle_deg)
            lo, hi = lo[wide], hi[wide]
        return obj, _run_bits(obj.size, lo, hi)
    lo, hi, arc, rest = _best_runs(splittable, units, unit_pos, size, prefix, total)
    if config.vehicle_split is VehicleSplit.ANGLE_THRESHOLD:
        wide = _wide_apart(arc, rest, config.split_angle_deg)
        lo, hi = lo[wide], hi[wide]
    return obj, _run_bits(obj.size, lo, hi)


def _by_cluster_and_heading(
    obj: np.ndarray, cluster: np.ndarray, theta_rad: np.ndarray, num_labels: int
) -> tuple[np.ndarray, np.ndarray]:
    """Objects sorted by cluster id, then by heading in [0, 2π).

    Args:
        obj: (k,) int64 object ids.
        cluster: (k,) int64 their cluster ids, in [0, num_labels).
        theta_rad: (k,) float64 their headings, rad.
        num_labels: How many cluster ids there can be (picks the sort key's width).

    Returns:
        obj: (k,) the ids in that order.
        theta: (k,) float64 their headings reduced to [0, 2π), rad.
    """
    # yaw % 2π: for |yaw| < 2π the remainder is yaw + 2π [yaw < 0], bit for bit (signed zeros
    # included), which is cheaper where there are many headings
    if theta_rad.size > 64 and np.abs(theta_rad).max() < _TWO_PI:
        theta = theta_rad + _TWO_PI * (theta_rad < 0.0)
    else:
        theta = theta_rad % _TWO_PI
    order = theta.argsort()
    # then a stable sort by cluster: numpy radix-sorts 16-bit keys (lexsort takes twice as long)
    key = cluster[order]
    order = order[(key.astype(np.int16) if num_labels <= _INT16_MAX else key).argsort(kind="stable")]
    return obj[order], theta[order]


def _best_runs(
    splittable: np.ndarray,
    units: np.ndarray,
    unit_pos: np.ndarray,
    size: np.ndarray,
    prefix: np.ndarray,
    total: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each splittable cluster's best run [lo, hi) of sorted positions, scored as in
    :func:`_split_headings` over every (start unit, end unit) candidate.

    Args:
        splittable: (c,) bool clusters whose headings differ.
        units: (c,) int64 distinct headings per cluster.
        unit_pos: (u,) int64 sorted position where each unit starts.
        size: (c,) int64 members per cluster.
        prefix: (k + 1,) complex128 prefix sums of the sorted heading vectors.
        total: (c,) complex128 each cluster's heading sum.

    Returns:
        lo, hi: (s,) int64 the runs' sorted positions, one per cluster with candidates.
        arc, rest: (s,) complex128 the heading sums inside and outside each run.
    """
    unit_cluster = _index(0, size.size).repeat(units)
    # Candidates (start unit, end unit), start < end < m, over the m units of each splittable
    # cluster: a run ending at the last unit, [a, m), is the same partition as [0, a), so every
    # partition is scored exactly once, in (start, length) order.
    reach = np.where(splittable[unit_cluster], units.cumsum()[unit_cluster], _index(1, unit_pos.size + 1))
    first, second = _forward_pairs(reach)
    lo, hi = unit_pos[first], unit_pos[second]
    cand_cluster = unit_cluster[first]
    arc = prefix[hi] - prefix[lo]
    rest = total[cand_cluster] - arc
    k = hi - lo  # members in the run
    score = _sq_abs(arc) / k + _sq_abs(rest) / (size[cand_cluster] - k)
    # each cluster's best run: the first of its highest score (scores are >= 0; top stays -1
    # for clusters without candidates)
    top = np.full(size.size, -1.0)
    np.maximum.at(top, cand_cluster, score)
    best = (score >= top[cand_cluster]).nonzero()[0]
    if best.size > np.count_nonzero(top >= 0.0):  # tied runs: keep each cluster's first
        best_cluster = cand_cluster[best]
        keep = np.empty(best.size, dtype=bool)
        keep[0] = True
        np.not_equal(best_cluster[1:], best_cluster[:-1], out=keep[1:])
        best = best[keep]
    return lo[best], hi[best], arc[best], rest[best]


def _wide_apart(sum_a: np.ndarray, sum_b: np.ndarray, split_angle_deg: float) -> np.ndarray:
    """Whether the mean directions of two groups differ by more than the split angle.

    Args:
        sum_a: (k,) complex128 heading sums (cos + i sin) of one group of each split.
        sum_b: (k,) complex128 those of the other group.
        split_angle_deg: Threshold, degrees.

    Returns:
        (k,) bool. A zero mean vector has no direction: atan2(0, 0) = 0 keeps such a cluster whole.
    """
    ax, ay, bx, by = sum_a.real, sum_a.imag, sum_b.real, sum_b.imag
    # math.radians is the same product x * (π / 180) as np.deg2rad, without a ufunc call
    return np.arctan2(np.abs(ax * by - ay * bx), ax * bx + ay * by) > math.radians(split_angle_deg)


def _run_bits(n: int, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(n,) int64: 1 at the sorted positions of the runs [lo, hi) (disjoint), else 0."""
    step = np.zeros(n, dtype=np.int64)  # +1 at lo, -1 at hi, summed
    step[lo] = 1
    step[hi] = -1
    return step.cumsum()
