"""Tests for graphsim.runtime.preprocessing.clustering: scikit-learn as the oracle, analytic cases, invariances."""

from __future__ import annotations

import itertools
import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from sklearn.cluster import DBSCAN, KMeans

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing import clustering as clustering_module
from graphsim.runtime.preprocessing.clustering import cluster_window
from graphsim.runtime.preprocessing.config import (
    ClassThresholds,
    Clustering,
    PedOrientationClosure,
    PreprocessConfig,
    VehicleSplit,
)
from graphsim.runtime.preprocessing.motion import SPEED_TIE_MPS
from graphsim.runtime.preprocessing.tracks import Category

PED, VEH, BIC, OTH = Category.PEDESTRIAN, Category.VEHICLE, Category.BICYCLE, Category.OTHER
CLASSES = (PED, VEH, BIC)
TIE_TOL = 1e-6
HYPOTHESIS = settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def partition(labels_row: np.ndarray) -> frozenset[frozenset[int]]:
    """The clusters of one frame as sets of columns (absent columns left out)."""
    groups: dict[int, set[int]] = {}
    for col, lab in enumerate(labels_row.tolist()):
        if lab >= 0:
            groups.setdefault(lab, set()).add(col)
    return frozenset(frozenset(g) for g in groups.values())


def eps_of(config: PreprocessConfig, c: Category) -> float:
    e = config.dbscan_eps_m
    return {PED: e.pedestrian, VEH: e.vehicle, BIC: e.bicycle}[c]


def threshold_of(config: PreprocessConfig, c: Category) -> float:
    s = config.speed_threshold_mps
    return {PED: s.pedestrian, VEH: s.vehicle, BIC: s.bicycle}[c]


# --------------------------------------------------------------------------- random scenes

SCALE_M = {PED: 4.0, VEH: 25.0, BIC: 10.0, OTH: 10.0}  # boxes a few eps wide: clusters of 1 to ~8


def random_scene(seed: int, t: int, u: int, heading_modes: int) -> tuple[np.ndarray, ...]:
    """Category, present, xy, yaw, speed for a random window; column 0 is the ego vehicle.

    Headings are drawn around ``heading_modes`` random directions so 2-means has structure.
    """
    rng = np.random.default_rng(seed)
    category = rng.choice([int(c) for c in (PED, VEH, BIC, OTH)], size=u).astype(np.int8)
    category[0] = VEH
    scale = np.array([SCALE_M[Category(c)] for c in category])
    xy = rng.uniform(0.0, 1.0, (t, u, 2)) * scale[None, :, None]
    modes = rng.uniform(-math.pi, math.pi, heading_modes)
    yaw = modes[rng.integers(0, heading_modes, (t, u))] + rng.normal(0.0, 0.3, (t, u))
    speed = rng.uniform(0.0, 4.0, (t, u)) * np.where(category == PED, 0.1, 1.0)[None, :]
    present = rng.random((t, u)) < 0.85
    present[:, 0] = True
    return category, present, xy, yaw, speed


def clustered_classes(category: np.ndarray, config: PreprocessConfig) -> list[Category | None]:
    """The class each column is clustered in (None: a singleton)."""
    out: list[Category | None] = [Category(c) if c in CLASSES else None for c in category.tolist()]
    if not config.ego_in_clustering:
        out[0] = None
    return out


def with_singletons(
    clusters: list[list[int]], category: np.ndarray, present_t: np.ndarray, config: PreprocessConfig
) -> frozenset[frozenset[int]]:
    """A frame's partition: ``clusters`` plus each present column that is never clustered alone."""
    classes = clustered_classes(category, config)
    singles = [[col] for col in np.flatnonzero(present_t) if classes[col] is None]
    return frozenset(frozenset(c) for c in clusters + singles)


def speed_groups(
    category: np.ndarray, present_t: np.ndarray, speed_t: np.ndarray, config: PreprocessConfig
) -> dict[tuple[Category, bool], list[int]]:
    """Present columns of each (class, moving) group in one frame."""
    groups: dict[tuple[Category, bool], list[int]] = {}
    for col, c in enumerate(clustered_classes(category, config)):
        if c is not None and present_t[col]:
            moving = speed_t[col] >= threshold_of(config, c) - SPEED_TIE_MPS
            groups.setdefault((c, bool(moving)), []).append(col)
    return groups


def assume_no_eps_ties(xy_t: np.ndarray, cols: list[int], eps_m: float) -> None:
    pts = xy_t[cols]
    dist = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    assume(not (np.abs(dist - eps_m) < TIE_TOL).any())


def sklearn_dbscan(xy_t: np.ndarray, cols: list[int], eps_m: float) -> list[list[int]]:
    labels = DBSCAN(eps=eps_m, min_samples=1).fit(xy_t[cols]).labels_
    assert (labels >= 0).all()
    return [[cols[i] for i in np.flatnonzero(labels == lab)] for lab in np.unique(labels)]


def two_means_costs(unit: np.ndarray) -> np.ndarray:
    """Within-group sum of squares of every 2-partition of unit vectors (brute force)."""
    n = len(unit)
    side = np.array(list(itertools.product([False, True], repeat=n - 1)), dtype=bool).reshape(-1, n - 1)
    side = np.concatenate([np.zeros((len(side), 1), dtype=bool), side], axis=1)[1:]  # member 0 on side False
    costs = np.zeros(len(side))
    for s in (side, ~side):
        k = s.sum(axis=1)
        sums = s.astype(float) @ unit
        costs += k - (sums * sums).sum(axis=1) / k
    return costs


def sklearn_heading_split(yaw_t: np.ndarray, cluster: list[int], config: PreprocessConfig) -> list[list[int]]:
    """scikit-learn's 2-means split of one DBSCAN cluster, with the threshold rule if configured."""
    unit = np.stack([np.cos(yaw_t[cluster]), np.sin(yaw_t[cluster])], axis=1)
    if len(cluster) < 2:
        return [cluster]
    costs = sorted(two_means_costs(unit))
    assume(len(costs) == 1 or costs[1] - costs[0] >= TIE_TOL)  # a unique optimum: the oracle is unambiguous
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ConvergenceWarning: sklearn found two real clusters
        km = KMeans(n_clusters=2, n_init=10, random_state=0).fit(unit)
    # KMeans (Lloyd from random starts) can miss the exact optimum; then it is no oracle for this case
    assume(km.inertia_ == pytest.approx(costs[0], abs=1e-9))
    if config.vehicle_split is VehicleSplit.ANGLE_THRESHOLD:
        c0, c1 = km.cluster_centers_
        angle = math.degrees(math.atan2(abs(c0[0] * c1[1] - c0[1] * c1[0]), float(c0 @ c1)))
        assume(abs(angle - config.split_angle_deg) >= TIE_TOL)
        if angle <= config.split_angle_deg:
            return [cluster]
    return [[cluster[i] for i in np.flatnonzero(km.labels_ == lab)] for lab in (0, 1)]


def expected_sklearn_partition(scene: tuple[np.ndarray, ...], t: int, config: PreprocessConfig) -> frozenset:
    """Frame t's partition from scikit-learn DBSCAN (and KMeans for vehicles and bicycles)."""
    category, present, xy, yaw, speed = scene
    clusters: list[list[int]] = []
    for (c, _moving), cols in speed_groups(category, present[t], speed[t], config).items():
        assume_no_eps_ties(xy[t], cols, eps_of(config, c))
        for cluster in sklearn_dbscan(xy[t], cols, eps_of(config, c)):
            clusters += [cluster] if c == PED else sklearn_heading_split(yaw[t], cluster, config)
    return with_singletons(clusters, category, present[t], config)


@HYPOTHESIS
@given(
    seed=st.integers(0, 2**32 - 1),
    t=st.integers(1, 3),
    u=st.integers(1, 24),
    heading_modes=st.integers(1, 3),
    split=st.sampled_from(list(VehicleSplit)),
    split_angle_deg=st.floats(5.0, 175.0),
    ego_in=st.booleans(),
)
def test_partition_equals_sklearn_dbscan_and_kmeans(seed, t, u, heading_modes, split, split_angle_deg, ego_in):
    config = PreprocessConfig(
        clustering=Clustering.NO_PED_ORIENTATION,
        vehicle_split=split,
        split_angle_deg=split_angle_deg,
        ego_in_clustering=ego_in,
    )
    scene = random_scene(seed, t, u, heading_modes)
    labels = cluster_window(*scene, config)
    for frame in range(t):
        assert partition(labels[frame]) == expected_sklearn_partition(scene, frame, config)


# ------------------------------------------------------------- moving-pedestrian reference


def reference_together(scene: tuple[np.ndarray, ...], t: int, i: int, j: int) -> bool:
    """The paper's pairwise rule written out for one pair."""
    _, present, xy, yaw, _ = scene
    same_facing = math.cos(yaw[t, i]) * math.cos(yaw[t, j]) + math.sin(yaw[t, i]) * math.sin(yaw[t, j]) > 0
    apart = (
        t > 0
        and present[t - 1, i]
        and present[t - 1, j]
        and np.linalg.norm(xy[t, i] - xy[t, j]) > np.linalg.norm(xy[t - 1, i] - xy[t - 1, j])
    )
    return same_facing or not apart


def union_find_groups(members: list[int], linked: list[tuple[int, int]]) -> list[list[int]]:
    parent = {m: m for m in members}

    def root(m: int) -> int:
        while parent[m] != m:
            m = parent[m]
        return m

    for a, b in linked:
        parent[root(a)] = root(b)
    groups: dict[int, list[int]] = {}
    for m in members:
        groups.setdefault(root(m), []).append(m)
    return list(groups.values())


def expected_pedestrian_partition(scene: tuple[np.ndarray, ...], t: int, config: PreprocessConfig) -> frozenset:
    """Frame t's pedestrian clusters: sklearn DBSCAN, then the pairwise rule with the configured closure."""
    category, present, xy, _, speed = scene
    eps = config.dbscan_eps_m.pedestrian
    out: list[list[int]] = []
    for (c, moving), cols in speed_groups(category, present[t], speed[t], config).items():
        if c != PED:
            continue
        assume_no_eps_ties(xy[t], cols, eps)
        assume_no_moving_apart_ties(scene, t, cols)
        for cluster in sklearn_dbscan(xy[t], cols, eps):
            if not moving:
                out.append(cluster)
                continue
            linked = [
                (i, j)
                for i, j in itertools.combinations(cluster, 2)
                if reference_together(scene, t, i, j)
                and (
                    config.ped_orientation_closure is PedOrientationClosure.CLUSTER_COMPONENTS
                    or np.linalg.norm(xy[t, i] - xy[t, j]) <= eps
                )
            ]
            out += union_find_groups(cluster, linked)
    return frozenset(frozenset(g) for g in out)


def assume_no_moving_apart_ties(scene: tuple[np.ndarray, ...], t: int, cols: list[int]) -> None:
    _, present, xy, yaw, _ = scene
    for i, j in itertools.combinations(cols, 2):
        assume(abs(math.cos(yaw[t, i] - yaw[t, j])) >= TIE_TOL)
        if t > 0 and present[t - 1, i] and present[t - 1, j]:
            now = np.linalg.norm(xy[t, i] - xy[t, j])
            before = np.linalg.norm(xy[t - 1, i] - xy[t - 1, j])
            assume(abs(now - before) >= TIE_TOL)


def pedestrian_scene(seed: int, t: int, u: int) -> tuple[np.ndarray, ...]:
    """Pedestrians walking a short step per frame in a small square, so rules interact."""
    rng = np.random.default_rng(seed)
    category = np.full(u, int(PED), dtype=np.int8)
    category[0] = VEH
    start = rng.uniform(0.0, 3.0, (u, 2))
    steps = rng.normal(0.0, 0.15, (t, u, 2))
    steps[0] = 0.0
    xy = start[None] + np.cumsum(steps, axis=0)
    yaw = rng.uniform(-math.pi, math.pi, (t, u))
    speed = rng.uniform(0.0, 0.5, (t, u))
    present = rng.random((t, u)) < 0.85
    present[:, 0] = True
    return category, present, xy, yaw, speed


@HYPOTHESIS
@given(
    seed=st.integers(0, 2**32 - 1),
    t=st.integers(1, 4),
    u=st.integers(2, 12),
    closure=st.sampled_from(list(PedOrientationClosure)),
)
def test_moving_pedestrian_rule_equals_reference(seed, t, u, closure):
    config = PreprocessConfig(ped_orientation_closure=closure)
    scene = pedestrian_scene(seed, t, u)
    labels = cluster_window(*scene, config)
    for frame in range(t):
        peds = [col for col in range(1, u) if scene[1][frame, col]]
        got = frozenset(g for g in partition(labels[frame]) if g <= set(peds))
        assert got == expected_pedestrian_partition(scene, frame, config)


# ----------------------------------------------------------------------------- invariances


@HYPOTHESIS
@given(
    seed=st.integers(0, 2**32 - 1),
    t=st.integers(1, 4),
    u=st.integers(2, 20),
    clustering=st.sampled_from(list(Clustering)),
    closure=st.sampled_from(list(PedOrientationClosure)),
    split=st.sampled_from(list(VehicleSplit)),
)
def test_permuting_columns_permutes_partition(seed, t, u, clustering, closure, split):
    config = PreprocessConfig(clustering=clustering, ped_orientation_closure=closure, vehicle_split=split)
    category, present, xy, yaw, speed = random_scene(seed, t, u, heading_modes=2)
    perm = np.r_[0, 1 + np.random.default_rng(seed).permutation(u - 1)]  # the ego stays column 0
    labels = cluster_window(category, present, xy, yaw, speed, config)
    permuted = cluster_window(category[perm], present[:, perm], xy[:, perm], yaw[:, perm], speed[:, perm], config)
    for frame in range(t):
        mapped = frozenset(frozenset(int(perm[c]) for c in g) for g in partition(permuted[frame]))
        assert mapped == partition(labels[frame])


@HYPOTHESIS
@given(seed=st.integers(0, 2**32 - 1), t=st.integers(1, 4), u=st.integers(1, 20))
def test_labels_are_minus_one_exactly_where_absent(seed, t, u):
    scene = random_scene(seed, t, u, heading_modes=2)
    labels = cluster_window(*scene, PreprocessConfig())
    assert labels.dtype == np.int64 and labels.shape == (t, u)
    np.testing.assert_array_equal(labels < 0, ~scene[1])
    assert labels.min() >= -1 and labels.max() < 2 * u  # preprocessing sizes its cluster-size table by 2U


# --------------------------------------------------------------------------- analytic cases


def window(*objects: tuple[Category, list[tuple[float, float] | None], float, float]) -> tuple[np.ndarray, ...]:
    """Build arrays from (category, positions per frame or None if absent, yaw, speed) tuples.

    The speed applies from frame 1 on; frame 0 has speed 0 as the caller computes it.
    """
    t = len(objects[0][1])
    category = np.array([int(o[0]) for o in objects], dtype=np.int8)
    present = np.array([[o[1][f] is not None for o in objects] for f in range(t)])
    xy = np.array([[o[1][f] if o[1][f] is not None else (0.0, 0.0) for o in objects] for f in range(t)], dtype=float)
    yaw = np.tile(np.array([o[2] for o in objects], dtype=float), (t, 1))
    speed = np.tile(np.array([o[3] for o in objects], dtype=float), (t, 1))
    speed[0] = 0.0
    return category, present, xy, yaw, speed


def together(labels: np.ndarray, frame: int, i: int, j: int) -> bool:
    return bool(labels[frame, i] == labels[frame, j])


EGO_FAR = (VEH, [(500.0, 500.0), (500.0, 500.0)], 0.0, 0.0)
WALK = 1.4
PED_CASES = [
    pytest.param(
        window(EGO_FAR, (PED, [(0.0, 0.0), (0.14, 0.0)], 0.0, WALK), (PED, [(0.0, 1.0), (0.14, 1.0)], 0.0, WALK)),
        True,
        id="peds-side-by-side-same-direction-together",
    ),
    pytest.param(
        window(EGO_FAR, (PED, [(0.0, 0.0), (0.14, 0.0)], 0.0, WALK), (PED, [(1.4, 0.0), (1.26, 0.0)], math.pi, WALK)),
        True,
        id="peds-facing-each-other-approaching-together",
    ),
    pytest.param(
        window(EGO_FAR, (PED, [(0.0, 0.0), (-0.14, 0.0)], math.pi, WALK), (PED, [(0.5, 0.0), (0.64, 0.0)], 0.0, WALK)),
        False,
        id="peds-back-to-back-moving-apart-split",
    ),
    pytest.param(
        window(EGO_FAR, (PED, [(0.0, 0.0), (0.14, 0.0)], 0.0, WALK), (PED, [(1.0, 0.0), (1.3, 0.0)], 0.0, WALK)),
        True,
        id="peds-same-direction-moving-apart-together",
    ),
    pytest.param(
        window(EGO_FAR, (PED, [None, (0.0, 0.0)], 0.0, WALK), (PED, [(0.3, 0.0), (1.0, 0.0)], math.pi, WALK)),
        True,
        id="peds-opposite-one-absent-before-together",
    ),
    pytest.param(
        window(EGO_FAR, (PED, [(0.0, 0.0), (0.14, 0.0)], 0.0, WALK), (PED, [(0.0, 2.0), (0.14, 2.0)], 0.0, WALK)),
        False,
        id="peds-beyond-eps-split",
    ),
    pytest.param(
        window(EGO_FAR, (PED, [(0.0, 0.0), (0.0, 0.0)], 0.0, 0.0), (PED, [(0.5, 0.0), (0.5, 0.0)], 0.0, WALK)),
        False,
        id="stationary-and-moving-ped-split",
    ),
]


@pytest.mark.parametrize(("scene", "expected"), PED_CASES)
def test_pedestrian_pair(scene, expected):
    assert together(cluster_window(*scene, PreprocessConfig()), 1, 1, 2) is expected


def test_orientation_split_is_skipped_without_ped_orientation():
    scene = PED_CASES[2].values[0]  # back to back, moving apart
    config = PreprocessConfig(clustering=Clustering.NO_PED_ORIENTATION)
    assert together(cluster_window(*scene, config), 1, 1, 2)


def test_first_frame_counts_as_not_moving_apart():
    ego = (VEH, [(500.0, 500.0)], 0.0, 0.0)
    scene = window(ego, (PED, [(0.0, 0.0)], 0.0, WALK), (PED, [(0.5, 0.0)], math.pi, WALK))
    category, present, xy, yaw, speed = scene
    speed[0] = WALK  # moving already in frame 0, as if the caller had a previous frame
    assert together(cluster_window(category, present, xy, yaw, speed, PreprocessConfig()), 0, 1, 2)


@pytest.mark.parametrize(
    "yaws",
    [pytest.param((0.0, 2.0, 4.0), id="headings-0-2-4-rad"), pytest.param((0.0, math.pi, 1.0), id="headings-opposed")],
)
def test_stationary_pedestrians_with_mixed_headings_stay_together(yaws):
    scene = window(EGO_FAR, *[(PED, [(0.5 * k, 0.0), (0.5 * k, 0.0)], y, 0.0) for k, y in enumerate(yaws)])
    labels = cluster_window(*scene, PreprocessConfig())
    assert labels[1, 1] == labels[1, 2] == labels[1, 3]


def chain_scene() -> tuple[np.ndarray, ...]:
    """A-B-C 1.2 m apart in a line: A, C face +x, B faces -x, and B moves apart from both."""
    return window(
        EGO_FAR,
        (PED, [(0.1, 0.0), (0.0, 0.0)], 0.0, WALK),
        (PED, [(1.2, 0.0), (1.2, 0.0)], math.pi, WALK),
        (PED, [(2.3, 0.0), (2.4, 0.0)], 0.0, WALK),
    )


@pytest.mark.parametrize(
    ("config", "expected"),
    [
        pytest.param(PreprocessConfig(), {frozenset({1}), frozenset({2}), frozenset({3})}, id="components"),
        pytest.param(
            PreprocessConfig(ped_orientation_closure=PedOrientationClosure.CLUSTER_COMPONENTS),
            {frozenset({1, 3}), frozenset({2})},
            id="cluster-components",
        ),
        pytest.param(
            PreprocessConfig(clustering=Clustering.NO_PED_ORIENTATION),
            {frozenset({1, 2, 3})},
            id="no-ped-orientation",
        ),
    ],
)
def test_pedestrian_closure_rules(config, expected):
    labels = cluster_window(*chain_scene(), config)
    assert partition(labels[1]) - {frozenset({0})} == expected


DRIVE = 10.0
CAR_CASES = [
    pytest.param(
        window(EGO_FAR, (VEH, [(0.0, 0.0), (1.0, 0.0)], 0.0, DRIVE), (VEH, [(0.0, 3.0), (1.0, 3.0)], 1.0, DRIVE)),
        VehicleSplit.KMEANS,
        False,
        id="cars-side-by-side-1deg-kmeans-splits",
    ),
    pytest.param(
        window(EGO_FAR, (VEH, [(0.0, 0.0), (1.0, 0.0)], 0.0, DRIVE), (VEH, [(0.0, 3.0), (1.0, 3.0)], 1.0, DRIVE)),
        VehicleSplit.ANGLE_THRESHOLD,
        True,
        id="cars-side-by-side-1deg-angle-threshold-keeps",
    ),
    pytest.param(
        window(EGO_FAR, (VEH, [(0.0, 0.0), (1.0, 0.0)], 0.0, DRIVE), (VEH, [(5.0, 3.0), (4.0, 3.0)], 180.0, DRIVE)),
        VehicleSplit.KMEANS,
        False,
        id="cars-opposite-directions-kmeans-splits",
    ),
    pytest.param(
        window(EGO_FAR, (VEH, [(0.0, 0.0), (1.0, 0.0)], 0.0, DRIVE), (VEH, [(5.0, 3.0), (4.0, 3.0)], 180.0, DRIVE)),
        VehicleSplit.ANGLE_THRESHOLD,
        False,
        id="cars-opposite-directions-angle-threshold-splits",
    ),
    pytest.param(
        window(EGO_FAR, (VEH, [(0.0, 0.0), (0.0, 0.0)], 30.0, 0.0), (VEH, [(5.0, 0.0), (5.0, 0.0)], 30.0, 0.0)),
        VehicleSplit.KMEANS,
        True,
        id="parked-cars-identical-headings-kmeans-keeps",
    ),
    pytest.param(
        window(EGO_FAR, (BIC, [(0.0, 0.0), (0.5, 0.0)], 0.0, 5.0), (BIC, [(2.0, 0.0), (1.5, 0.0)], 180.0, 5.0)),
        VehicleSplit.ANGLE_THRESHOLD,
        False,
        id="bicycles-opposite-directions-split",
    ),
    pytest.param(
        window(EGO_FAR, (VEH, [(0.0, 0.0), (0.0, 0.0)], 0.0, 0.0), (VEH, [(5.0, 0.0), (5.0, 0.0)], 180.0, 0.0)),
        VehicleSplit.ANGLE_THRESHOLD,
        False,
        id="parked-cars-opposite-directions-split",
    ),
]


def degrees_to_rad(scene: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
    category, present, xy, yaw, speed = scene
    return category, present, xy, np.deg2rad(yaw), speed


@pytest.mark.parametrize(("scene", "split", "expected"), CAR_CASES)
def test_vehicle_pair(scene, split, expected):
    labels = cluster_window(*degrees_to_rad(scene), PreprocessConfig(vehicle_split=split))
    assert together(labels, 1, 1, 2) is expected


@pytest.mark.parametrize(
    ("delta_deg", "expected"),
    [pytest.param(44.0, True, id="44deg-below-threshold-keeps"), pytest.param(46.0, False, id="46deg-above-splits")],
)
def test_angle_threshold_boundary(delta_deg, expected):
    scene = window(EGO_FAR, (VEH, [(0.0, 0.0)] * 2, 10.0, 0.0), (VEH, [(4.0, 0.0)] * 2, 10.0 + delta_deg, 0.0))
    config = PreprocessConfig(vehicle_split=VehicleSplit.ANGLE_THRESHOLD, split_angle_deg=45.0)
    assert together(cluster_window(*degrees_to_rad(scene), config), 1, 1, 2) is expected


def test_two_means_groups_the_nearer_headings():
    headings_deg = (0.0, 10.0, 180.0)
    scene = window(EGO_FAR, *[(VEH, [(2.0 * k, 0.0)] * 2, h, 0.0) for k, h in enumerate(headings_deg)])
    labels = cluster_window(*degrees_to_rad(scene), PreprocessConfig(vehicle_split=VehicleSplit.KMEANS))
    assert partition(labels[1]) == {frozenset({0}), frozenset({1, 2}), frozenset({3})}


def test_heading_split_wraps_around_the_circle():
    headings_deg = (350.0, 5.0, 170.0, 185.0)
    scene = window(EGO_FAR, *[(VEH, [(2.0 * k, 0.0)] * 2, h, 0.0) for k, h in enumerate(headings_deg)])
    labels = cluster_window(*degrees_to_rad(scene), PreprocessConfig(vehicle_split=VehicleSplit.KMEANS))
    assert partition(labels[1]) == {frozenset({0}), frozenset({1, 2}), frozenset({3, 4})}


@pytest.mark.parametrize(
    ("ego_in", "expected"), [pytest.param(True, True, id="ego-in"), pytest.param(False, False, id="ego-out")]
)
def test_ego_in_clustering(ego_in, expected):
    scene = window((VEH, [(0.0, 0.0), (1.0, 0.0)], 0.0, DRIVE), (VEH, [(6.0, 0.0), (7.0, 0.0)], 0.0, DRIVE))
    labels = cluster_window(*scene, PreprocessConfig(ego_in_clustering=ego_in))
    assert together(labels, 1, 0, 1) is expected


def test_absent_objects_are_minus_one():
    scene = window(
        (VEH, [(0.0, 0.0), (1.0, 0.0)], 0.0, DRIVE),
        (PED, [None, (1.0, 1.0)], 0.0, WALK),
        (VEH, [(3.0, 0.0), None], 0.0, DRIVE),
    )
    labels = cluster_window(*scene, PreprocessConfig())
    np.testing.assert_array_equal(labels == -1, [[False, True, False], [False, False, True]])


@pytest.mark.parametrize("other_at", [pytest.param(0, id="on-the-ego"), pytest.param(1, id="on-a-pedestrian")])
def test_other_objects_never_join(other_at):
    spots = [(0.0, 0.0), (20.0, 0.0)]
    scene = window(
        (VEH, [spots[0]] * 2, 0.0, 0.0),
        (PED, [spots[1]] * 2, 0.0, 0.0),
        (OTH, [spots[other_at]] * 2, 0.0, 0.0),
        (OTH, [spots[other_at]] * 2, 0.0, 0.0),
    )
    labels = cluster_window(*scene, PreprocessConfig())
    assert len(set(labels[1].tolist())) == 4


@pytest.mark.parametrize(
    ("gap_m", "expected_clusters"),
    [pytest.param(9.0, 1, id="9m-gap-one-chain"), pytest.param(11.0, 2, id="11m-gap-two")],
)
def test_long_chain_of_parked_cars_in_shuffled_columns(gap_m, expected_clusters):
    u = 60
    along_m = np.r_[np.arange(30) * 5.0, 145.0 + gap_m + np.arange(30) * 5.0]
    perm = np.r_[0, 1 + np.random.default_rng(3).permutation(u - 1)]
    xy = np.zeros((2, u, 2))
    xy[:, perm, 0] = along_m
    category = np.full(u, int(VEH), dtype=np.int8)
    labels = cluster_window(category, np.ones((2, u), bool), xy, np.zeros((2, u)), np.zeros((2, u)), PreprocessConfig())
    assert [len(partition(row)) for row in labels] == [expected_clusters] * 2


def test_frame_without_pedestrians():
    scene = window(
        (VEH, [(0.0, 0.0), (1.0, 0.0)], 0.0, DRIVE),
        (VEH, [(4.0, 0.0), (5.0, 0.0)], 0.0, DRIVE),
        (BIC, [(30.0, 0.0), (30.0, 0.0)], 1.0, 0.0),
    )
    labels = cluster_window(*scene, PreprocessConfig())
    assert partition(labels[1]) == {frozenset({0, 1}), frozenset({2})}


def test_ego_alone():
    labels = cluster_window(*window((VEH, [(0.0, 0.0)] * 3, 0.0, 0.0)), PreprocessConfig())
    assert labels.shape == (3, 1) and (labels >= 0).all()


def test_clustering_none_gives_singletons():
    scene = window(
        EGO_FAR,
        (PED, [(0.0, 0.0), (0.0, 0.0)], 0.0, 0.0),
        (PED, [(0.2, 0.0), (0.2, 0.0)], 0.0, 0.0),
        (VEH, [None, (0.4, 0.0)], 0.0, 0.0),
    )
    labels = cluster_window(*scene, PreprocessConfig(clustering=Clustering.NONE))
    assert partition(labels[1]) == {frozenset({c}) for c in range(4)}
    assert labels[0, 3] == -1


def test_speed_threshold_is_inclusive():
    config = PreprocessConfig(speed_threshold_mps=ClassThresholds(0.2, 2.0, 2.0))
    scene = window(
        EGO_FAR,
        (VEH, [(0.0, 0.0), (0.2, 0.0)], 0.0, 2.0),
        (VEH, [(3.0, 0.0), (3.0, 0.0)], 0.0, 0.0),
        (VEH, [(6.0, 0.0), (6.2, 0.0)], 0.0, 2.0),
    )
    labels = cluster_window(*scene, config)
    assert partition(labels[1]) == {frozenset({0}), frozenset({1, 3}), frozenset({2})}


@pytest.mark.parametrize(
    ("field", "shape"),
    [
        pytest.param("category", (4,), id="category"),
        pytest.param("xy_m", (2, 3, 3), id="xy"),
        pytest.param("yaw_rad", (3, 3), id="yaw"),
        pytest.param("speed_mps", (2, 2), id="speed"),
    ],
)
def test_shape_mismatch_names_the_field(field, shape):
    arrays = {
        "category": np.full(3, int(VEH), dtype=np.int8),
        "present": np.ones((2, 3), dtype=bool),
        "xy_m": np.zeros((2, 3, 2)),
        "yaw_rad": np.zeros((2, 3)),
        "speed_mps": np.zeros((2, 3)),
    }
    arrays[field] = np.zeros(shape, dtype=arrays[field].dtype)
    with pytest.raises(GraphsimInputError, match=field):
        cluster_window(**arrays, config=PreprocessConfig())


# ------------------------------------------------------- repeated headings, block layouts


def brute_heading_split(yaw_t: np.ndarray, cluster: list[int], config: PreprocessConfig) -> list[list[int]]:
    """The exact 2-means split of one cluster by enumerating every partition (scikit-learn's
    KMeans is unreliable on exactly repeated points), with the threshold rule if configured.
    A cluster of identical headings is never split."""
    if len(set(yaw_t[cluster].tolist())) < 2:
        return [cluster]
    unit = np.stack([np.cos(yaw_t[cluster]), np.sin(yaw_t[cluster])], axis=1)
    n = len(cluster)
    side = np.array(list(itertools.product([False, True], repeat=n - 1)), dtype=bool).reshape(-1, n - 1)
    side = np.concatenate([np.zeros((len(side), 1), dtype=bool), side], axis=1)[1:]  # as in two_means_costs
    costs = two_means_costs(unit)
    order = np.argsort(costs)
    assume(len(costs) == 1 or costs[order[1]] - costs[order[0]] >= TIE_TOL)  # a unique optimum
    best = side[order[0]]
    if config.vehicle_split is VehicleSplit.ANGLE_THRESHOLD:
        a, b = unit[best].mean(axis=0), unit[~best].mean(axis=0)
        angle = math.degrees(math.atan2(abs(a[0] * b[1] - a[1] * b[0]), float(a @ b)))
        assume(abs(angle - config.split_angle_deg) >= TIE_TOL)
        if angle <= config.split_angle_deg:
            return [cluster]
    return [[c for c, s in zip(cluster, best, strict=True) if s == flag] for flag in (False, True)]


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(
    seed=st.integers(0, 2**32 - 1),
    u=st.integers(3, 16),
    heading_modes=st.integers(2, 4),
    split=st.sampled_from(list(VehicleSplit)),
)
def test_heading_split_is_exact_with_repeated_headings(seed, u, heading_modes, split):
    """Vehicles driving along a few lane directions share headings exactly; the 2-means split
    (which only considers cuts between distinct headings) still finds the exact optimum."""
    config = PreprocessConfig(clustering=Clustering.NO_PED_ORIENTATION, vehicle_split=split, split_angle_deg=30.0)
    category, present, xy, _, speed = random_scene(seed, 1, u, heading_modes)
    rng = np.random.default_rng(seed)
    lanes = rng.uniform(-math.pi, math.pi, heading_modes)
    yaw = lanes[rng.integers(0, heading_modes, (1, u))]  # exactly repeated values
    clusters: list[list[int]] = []
    for (c, _moving), cols in speed_groups(category, present[0], speed[0], config).items():
        assume_no_eps_ties(xy[0], cols, eps_of(config, c))
        for cluster in sklearn_dbscan(xy[0], cols, eps_of(config, c)):
            clusters += [cluster] if c == PED else brute_heading_split(yaw[0], cluster, config)
    labels = cluster_window(category, present, xy, yaw, speed, config)
    assert partition(labels[0]) == with_singletons(clusters, category, present[0], config)


def dense_dbscan_partition(category: np.ndarray, xy_t: np.ndarray, speed_t: np.ndarray, config: PreprocessConfig):
    """One frame's DBSCAN partition from all pairs (every object present), with the float64 test
    ``dx * dx + dy * dy <= eps * eps`` exactly as written (ties at eps join)."""
    groups = speed_groups(category, np.ones(len(category), bool), speed_t, config)
    clusters: list[list[int]] = []
    for (c, _moving), cols in groups.items():
        eps = eps_of(config, c)
        linked = [
            (i, j)
            for i, j in itertools.combinations(cols, 2)
            if (xy_t[i, 0] - xy_t[j, 0]) ** 2 + (xy_t[i, 1] - xy_t[j, 1]) ** 2 <= eps * eps
        ]
        clusters += union_find_groups(cols, linked)
    return with_singletons(clusters, category, np.ones(len(category), bool), config)


@HYPOTHESIS
@given(
    seed=st.integers(0, 2**32 - 1),
    t=st.integers(1, 3),
    u=st.integers(2, 40),
    offset_m=st.sampled_from([0.0, -3.0e3, 4.0e6, 6.0e7]),
)
def test_neighbour_search_finds_every_pair_within_eps(seed, t, u, offset_m):
    """The sorted candidate search misses no pair: positions on a 0.5 m grid (exact in float64,
    also far from the origin) put many pairs at exactly eps, and every such pair must join."""
    config = PreprocessConfig(clustering=Clustering.NO_PED_ORIENTATION)
    rng = np.random.default_rng(seed)
    category = rng.choice([int(c) for c in (PED, VEH, BIC, OTH)], size=u).astype(np.int8)
    category[0] = VEH
    xy = offset_m + 0.5 * rng.integers(0, 60, (t, u, 2)).astype(float)
    speed = rng.choice([0.0, 3.0], size=(t, u))
    yaw = np.zeros((t, u))  # one heading: no orientation split, the partition is DBSCAN's
    labels = cluster_window(category, np.ones((t, u), bool), xy, yaw, speed, config)
    for frame in range(t):
        assert partition(labels[frame]) == dense_dbscan_partition(category, xy[frame], speed[frame], config)


@HYPOTHESIS
@given(
    seed=st.integers(0, 2**32 - 1),
    t=st.integers(1, 4),
    u=st.integers(2, 60),
    clustering=st.sampled_from(list(Clustering)),
    closure=st.sampled_from(list(PedOrientationClosure)),
    split=st.sampled_from(list(VehicleSplit)),
    ego_in=st.booleans(),
)
def test_heading_sort_without_16_bit_keys_gives_identical_labels(seed, t, u, clustering, closure, split, ego_in):
    """Heading split members are sorted by cluster with 16-bit keys where the ids fit; the wide-key
    fallback must give the same labels."""
    config = PreprocessConfig(
        clustering=clustering, ped_orientation_closure=closure, vehicle_split=split, ego_in_clustering=ego_in
    )
    scene = random_scene(seed, t, u, heading_modes=3)
    narrow = cluster_window(*scene, config)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(clustering_module, "_INT16_MAX", 0)
        wide = cluster_window(*scene, config)
    np.testing.assert_array_equal(narrow, wide)


@HYPOTHESIS
@given(
    seed=st.integers(0, 2**32 - 1),
    t=st.integers(1, 4),
    u=st.integers(20, 80),
    turns=st.sampled_from([0, 1, 3]),
    split=st.sampled_from(list(VehicleSplit)),
)
def test_headings_equal_to_their_reduced_angle_give_identical_labels(seed, t, u, turns, split):
    """Headings are reduced to [0, 2π) before sorting, by an addition while all lie within one turn
    of 0 and by the remainder otherwise; both give the labels of the remainder's values exactly
    (signed zeros and exact multiples of π included)."""
    config = PreprocessConfig(clustering=Clustering.NO_PED_ORIENTATION, vehicle_split=split)
    category, present, xy, yaw, speed = random_scene(seed, t, u, heading_modes=3)
    rng = np.random.default_rng(seed)
    yaw = yaw + 2.0 * math.pi * rng.integers(-turns, turns + 1, yaw.shape)
    yaw.flat[rng.integers(0, yaw.size, 4)] = [-0.0, 0.0, -math.pi, math.pi]
    reduced = yaw % (2.0 * math.pi)
    np.testing.assert_array_equal(
        cluster_window(category, present, xy, yaw, speed, config),
        cluster_window(category, present, xy, reduced, speed, config),
    )


def test_alternating_configs_use_their_own_eps():
    """Per-config tables are cached for the last config seen: switching back and forth, and an equal
    config built anew, still cluster with each config's own eps."""
    category = np.full(2, int(VEH), dtype=np.int8)
    xy = np.array([[[0.0, 0.0], [5.0, 0.0]]])
    scene = (category, np.ones((1, 2), bool), xy, np.zeros((1, 2)), np.zeros((1, 2)))
    wide = PreprocessConfig(dbscan_eps_m=ClassThresholds(1.5, 10.0, 5.0))
    narrow = PreprocessConfig(dbscan_eps_m=ClassThresholds(1.5, 3.0, 5.0))
    joined = [len(partition(cluster_window(*scene, config)[0])) == 1 for config in (wide, narrow, wide, narrow)]
    assert joined == [True, False, True, False]
    assert len(partition(cluster_window(*scene, PreprocessConfig(dbscan_eps_m=ClassThresholds(1.5, 3.0, 5.0)))[0])) == 2
