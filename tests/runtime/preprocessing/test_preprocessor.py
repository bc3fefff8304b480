import math

import numpy as np
import pytest

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import (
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
from graphsim.runtime.preprocessing.preprocessor import (
    Preprocessor,
    dynamics_reference,
    normalise_adjacency,
    select_nodes_reference,
)
from graphsim.runtime.preprocessing.tracks import frame_from_proto
from graphsim.runtime.proto import pb
from tests.runtime.helpers import frame, obj, straight_lane_map

DT_NS = 100_000_000
RAW = PreprocessConfig(adjacency_norm=AdjacencyNorm.NONE)


def _frames(objects_per_frame, ego_xy=lambda t: (-40.0 + t, 0.0)):
    return [frame_from_proto(frame(t * DT_NS, ego_xy(t), objs)) for t, objs in enumerate(objects_per_frame)]


def _static(objects, t_frames=5):
    return _frames([list(objects)] * t_frames)


def _node(inputs, track_id, target=0):
    return inputs.node_track_ids[target].index(track_id)


def test_first_frame_speed_is_zero_and_speed_is_in_metres_per_second():
    frames = _frames([[obj("p", pb.PEDESTRIAN, 0.0, 5.0 + 0.1 * t)] for t in range(5)])
    out = Preprocessor(straight_lane_map(), RAW).prepare_frames(frames)
    speed = out.nodes[0, :, 0, 4] * RAW.scales.speed_mps
    np.testing.assert_allclose(speed, [0.0, 1.0, 1.0, 1.0, 1.0], atol=1e-5)
    # 1 m/s >= 0.2 m/s: moving from the second frame on
    np.testing.assert_array_equal(out.nodes[0, :, 0, 0:2], [[1, 0], [0, 1], [0, 1], [0, 1], [0, 1]])


def test_paper_speed_mode_divides_by_the_frame_rate():
    cfg = PreprocessConfig(speed_mode=SpeedMode.PAPER, adjacency_norm=AdjacencyNorm.NONE)
    frames = _frames([[obj("p", pb.PEDESTRIAN, 0.0, 5.0 + 0.1 * t)] for t in range(5)])
    out = Preprocessor(straight_lane_map(), cfg).prepare_frames(frames)
    np.testing.assert_allclose(out.nodes[0, 1:, 0, 4] * cfg.scales.speed_mps, 0.01, atol=1e-6)
    np.testing.assert_array_equal(out.nodes[0, 1:, 0, 0], 1.0)  # 0.01 < 0.2: stationary


@pytest.mark.parametrize(
    ("mode", "east", "west"),
    [(RelativeXY.SIGNED, 1.0, -1.0), (RelativeXY.UNIT, 1.0, 0.0), (RelativeXY.PAPER, 1.0, -1.25)],
    ids=["signed", "unit", "paper-literal"],
)
def test_relative_xy_clip_at_20_m(mode, east, west):
    cfg = PreprocessConfig(relative_xy=mode)
    objects = [
        obj("p", pb.PEDESTRIAN, 0.0, 5.0),
        obj("far_e", pb.PEDESTRIAN, 25.0, 5.0),
        obj("far_w", pb.PEDESTRIAN, -25.0, 5.0),
    ]
    out = Preprocessor(straight_lane_map(), cfg).prepare_frames(_static(objects), targets=["p"])
    # other pedestrians use the third section (values 14..20): x at 16
    assert out.nodes[0, -1, _node(out, "far_e"), 16] == pytest.approx(east)
    assert out.nodes[0, -1, _node(out, "far_w"), 16] == pytest.approx(west)


def test_feature_sections_by_object_type():
    objects = [
        obj("p", pb.PEDESTRIAN, 0.0, 5.0),
        obj("q", pb.PEDESTRIAN, 3.0, 5.0),
        obj("car", pb.VEHICLE, 5.0, 0.0, length=4.0, width=2.0),
        obj("bike", pb.BICYCLE, -5.0, 1.0),
    ]
    out = Preprocessor(straight_lane_map(), RAW).prepare_frames(_static(objects), targets=["p"])
    nodes = out.nodes[0, -1]
    assert out.node_track_ids[0][:2] == ("p", "ego")
    for track_id, section in [("p", 0), ("ego", 1), ("q", 2), ("car", 3), ("bike", 4)]:
        row = nodes[_node(out, track_id)]
        nonzero_sections = sorted({i // 7 for i in np.flatnonzero(row)})
        assert nonzero_sections == [section], track_id
    car = nodes[_node(out, "car")]
    np.testing.assert_allclose(car[21:28], [1, 0, 5 / 20, -5 / 20, 0, 4 / 12, 2 / 3], atol=1e-6)
    np.testing.assert_allclose(nodes[0, 0:4], [1, 0, 0, 0])


def _quarter_circle_map(radius_m=50.0, width_m=3.5):
    """A left-turning lane on a circle around the origin, from angle 0 to pi/2 (counter-clockwise)."""
    angles = np.linspace(0.0, math.pi / 2, 181)
    inner, outer = radius_m - width_m / 2, radius_m + width_m / 2
    ring = [pb.Point2(x=outer * math.cos(a), y=outer * math.sin(a)) for a in angles]
    ring += [pb.Point2(x=inner * math.cos(a), y=inner * math.sin(a)) for a in angles[::-1]]
    lane = pb.Lane(
        id="curve",
        centerline=[pb.Point2(x=radius_m * math.cos(a), y=radius_m * math.sin(a)) for a in angles],
        width=width_m,
    )
    return pb.LaneMap(frame_id="map", lanes=[lane], drivable_areas=[pb.Polygon(id="road", points=ring)])


@pytest.mark.parametrize(
    ("sign", "approaching_b", "passed_b"),
    [(ImportanceSign.PAPER, 0.75, 0.25), (ImportanceSign.FLIPPED, 0.25, 0.75)],
    ids=["paper", "flipped"],
)
def test_relative_importance_along_a_curved_lane(sign, approaching_b, passed_b):
    radius = 50.0
    theta_ped = math.pi / 4
    ped = obj("p", pb.PEDESTRIAN, 53.0 * math.cos(theta_ped), 53.0 * math.sin(theta_ped))
    # 10 m of arc before (approaching) and after (passed) the pedestrian's projection
    th_a, th_p = theta_ped - 10.0 / radius, theta_ped + 10.0 / radius
    car_a = obj("car_a", pb.VEHICLE, radius * math.cos(th_a), radius * math.sin(th_a), yaw=th_a + math.pi / 2)
    car_p = obj("car_p", pb.VEHICLE, radius * math.cos(th_p), radius * math.sin(th_p), yaw=th_p + math.pi / 2)
    cfg = PreprocessConfig(adjacency_norm=AdjacencyNorm.NONE, importance_sign=sign, ego_always_node=False)
    frames = _frames([[ped, car_a, car_p]] * 5, ego_xy=lambda t: (500.0, 500.0))
    out = Preprocessor(_quarter_circle_map(radius), cfg).prepare_frames(frames)
    adj = out.adjacency[0, -1]
    for track_id, b in [("car_a", approaching_b), ("car_p", passed_b)]:
        i = _node(out, track_id)
        chord = math.dist((ped.x, ped.y), (car_a.x, car_a.y))
        expected = (1 - b) * (1 - chord / 20.0)
        assert adj[0, i] == pytest.approx(expected, abs=0.01), track_id
        assert adj[i, 0] == adj[0, i]


def test_object_off_the_drivable_area_gets_half_importance():
    objects = [obj("p", pb.PEDESTRIAN, 0.0, 5.0), obj("q", pb.PEDESTRIAN, 8.0, 5.0)]
    out = Preprocessor(straight_lane_map(), RAW).prepare_frames(_static(objects), targets=["p"])
    i = _node(out, "q")
    assert out.adjacency[0, -1, 0, i] == pytest.approx((1 - 0.5) * (1 - 8.0 / 20.0))


def test_absent_object_is_isolated_in_the_frames_it_misses():
    p = obj("p", pb.PEDESTRIAN, 0.0, 5.0)
    q = obj("q", pb.PEDESTRIAN, 1.0, 5.0)
    frames = _frames([[p, q], [p], [p], [p, q], [p, q]])
    out = Preprocessor(straight_lane_map(), RAW).prepare_frames(frames, targets=["p"])
    i = _node(out, "q")
    for t in (1, 2):
        row = out.adjacency[0, t, i]
        assert row[i] == 1.0
        assert np.count_nonzero(row) == 1
        assert np.count_nonzero(out.adjacency[0, t, :, i]) == 1
        assert not out.nodes[0, t, i].any()
    assert out.adjacency[0, 3, 0, i] > 0


def test_cluster_members_are_fully_connected():
    objects = [
        obj("p", pb.PEDESTRIAN, 0.0, 5.0),
        obj("c1", pb.VEHICLE, 10.0, 0.0),
        obj("c2", pb.VEHICLE, 16.0, 0.0),
        obj("c3", pb.VEHICLE, 40.0, 30.0),
    ]
    cfg = PreprocessConfig(adjacency_norm=AdjacencyNorm.NONE, node_radius_m=60.0)
    out = Preprocessor(straight_lane_map(), cfg).prepare_frames(_static(objects), targets=["p"])
    adj = out.adjacency[0, -1]
    c1, c2, c3 = (_node(out, k) for k in ("c1", "c2", "c3"))
    assert adj[c1, c2] == adj[c2, c1] == 1.0
    assert adj[c1, c3] == 0.0
    assert adj[0, c3] == 0.0  # beyond 20 m: D = 1
    np.testing.assert_array_equal(np.diagonal(adj), 1.0)
    np.testing.assert_array_equal(adj, adj.T)


def test_reordering_input_objects_changes_nothing():
    rng = np.random.default_rng(3)
    base = [obj(f"o{i}", int(rng.integers(1, 4)), *rng.uniform(-25, 25, 2), yaw=rng.uniform(-3, 3)) for i in range(30)]
    base.append(obj("target", pb.PEDESTRIAN, 0.0, 4.0))
    frames_a = _frames([[*base] for _ in range(5)])
    shuffled = [base[i] for i in rng.permutation(len(base))]
    frames_b = _frames([[*shuffled] for _ in range(5)])
    prep = Preprocessor(straight_lane_map(), PreprocessConfig())
    a = prep.prepare_frames(frames_a)
    b = prep.prepare_frames(frames_b)
    assert a.target_track_ids == b.target_track_ids
    assert a.node_track_ids == b.node_track_ids
    for name in ("nodes", "adjacency", "node_mask", "ped_dynamics", "ego_dynamics"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_objects_at_exactly_the_same_distance_are_ordered_by_track_id():
    """Equal node keys (mirror-image positions) fall back to track-id order, whatever the input order."""
    ring = [
        obj(name, pb.VEHICLE, x, y) for name, (x, y) in zip("dcab", [(3, 4), (-3, 4), (3, -4), (-3, -4)], strict=True)
    ]
    ring.append(obj("near", pb.VEHICLE, 1.0, 0.0))
    target = obj("p", pb.PEDESTRIAN, 0.0, 0.0)
    prep = Preprocessor(straight_lane_map(), PreprocessConfig())
    for objects in ([target, *ring], [*ring[::-1], target]):
        out = prep.prepare_frames(_static(objects, t_frames=5))
        assert out.node_track_ids == (("p", "ego", "near", "a", "b", "c", "d"),)


def test_every_pedestrian_of_a_frame_in_one_call_padded_with_a_mask():
    near = [obj(f"q{i}", pb.PEDESTRIAN, 2.0 * i, 5.0) for i in range(1, 4)]
    objects = [obj("lonely", pb.PEDESTRIAN, 80.0, 5.0), obj("p", pb.PEDESTRIAN, 0.0, 5.0), *near]
    out = Preprocessor(straight_lane_map(), PreprocessConfig()).prepare_frames(_static(objects))
    assert out.target_track_ids == ("lonely", "p", "q1", "q2", "q3")
    lonely = out.target_track_ids.index("lonely")
    assert out.node_mask[lonely].sum() == 2  # itself and the ego
    assert out.node_mask.shape[1] == 5
    assert not out.nodes[lonely, :, 2:].any()
    padded = out.adjacency[lonely, :, 2:, :]
    assert not np.delete(padded, np.arange(2, 5), axis=-1).any()


def test_frame_without_pedestrians_gives_zero_targets():
    out = Preprocessor(straight_lane_map()).prepare_frames(_static([obj("car", pb.VEHICLE, 5.0, 0.0)]))
    assert out.num_targets == 0
    assert out.nodes.shape == (0, 5, 0, 35)


def test_short_window_is_an_error():
    frames = _static([obj("p", pb.PEDESTRIAN, 0.0, 5.0)], t_frames=4)
    with pytest.raises(GraphsimInputError, match="needs at least 5"):
        Preprocessor(straight_lane_map()).prepare_frames(frames)


@pytest.mark.parametrize(
    ("targets", "fragment"),
    [(["zz"], "not in the window"), (["car"], "not a pedestrian"), (["late"], "observed in 2 of 5")],
    ids=["unknown", "not-a-pedestrian", "partly-observed"],
)
def test_bad_targets_are_named(targets, fragment):
    p, car, late = obj("p", pb.PEDESTRIAN, 0, 5), obj("car", pb.VEHICLE, 5, 0), obj("late", pb.PEDESTRIAN, 3, 5)
    frames = _frames([[p, car], [p, car], [p, car], [p, car, late], [p, car, late]])
    with pytest.raises(GraphsimInputError, match=fragment):
        Preprocessor(straight_lane_map()).prepare_frames(frames, targets=targets)


def test_dynamics_global_and_target_relative():
    frames = _frames([[obj("p", pb.PEDESTRIAN, 100.0, 5.0 + 0.1 * t)] for t in range(5)])
    glob = Preprocessor(straight_lane_map(), PreprocessConfig()).prepare_frames(frames)
    np.testing.assert_allclose(glob.ped_dynamics[0, :, 0:2], [[100.0, 5.0 + 0.1 * t] for t in range(5)], atol=1e-4)
    np.testing.assert_allclose(glob.ped_dynamics[0, 1:, 2:], [[0.0, 100.0]] * 4, atol=1e-3)  # 0.1 m × 1000
    np.testing.assert_allclose(glob.ego_dynamics[0, 1:, 2:], [[1000.0, 0.0]] * 4, atol=1e-3)
    assert not glob.ped_dynamics[0, 0, 2:].any()
    rel = Preprocessor(straight_lane_map(), PreprocessConfig(dynamics_frame=DynamicsFrame.TARGET_RELATIVE))
    out = rel.prepare_frames(frames)
    np.testing.assert_allclose(out.ped_dynamics[0, -1], [0.0, 0.0, 0.0, 1.0], atol=1e-5)
    np.testing.assert_allclose(out.ego_dynamics[0, -1], [-136.0, -5.4, 10.0, 0.0], atol=1e-4)


@pytest.mark.parametrize("dynamics_frame", list(DynamicsFrame))
@pytest.mark.parametrize("rotated", [False, True], ids=["map-axes", "rotated"])
def test_dynamics_equal_the_one_target_reference_bit_for_bit(dynamics_frame, rotated):
    from graphsim.runtime.preprocessing.tracks import window_from_frames
    from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene

    pre = Preprocessor(grid_lane_map(), PreprocessConfig(dynamics_frame=dynamics_frame))
    rng = np.random.default_rng(0)
    for seed, targets in ((0, 12), (1, 1)):
        window = window_from_frames([frame_from_proto(f) for f in synthetic_scene(targets, 30, 5, seed=seed)])
        tgt = pre.select_targets(window, None)
        angle = rng.uniform(-math.pi, math.pi, len(tgt)) if rotated else None
        got, want = pre._dynamics(window, tgt, angle), dynamics_reference(window, tgt, angle, pre.config)
        for a, b in zip(got, want, strict=True):
            assert a.shape == b.shape == (len(tgt), 5, 4) and a.dtype == b.dtype == np.float32
            assert a.tobytes() == b.tobytes()
        assert not got[0][:, 0, 2:].any() and not got[1][:, 0, 2:].any()  # velocity 0 in the first frame


@pytest.mark.parametrize("config", [PreprocessConfig(), PreprocessConfig(ego_always_node=False, max_nodes=6)])
def test_node_selection_equals_the_one_target_reference(config):
    from graphsim.runtime.preprocessing.tracks import window_from_frames
    from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene

    pre = Preprocessor(grid_lane_map(), config)
    windows = [
        window_from_frames([frame_from_proto(f) for f in synthetic_scene(p, u, 5, seed=p)])
        for p, u in ((12, 60), (1, 6))
    ]
    # ties: two objects at exactly the same distance from the target, listed against track-id order
    tied = [obj("p", pb.PEDESTRIAN, 0.0, 5.0), obj("z", pb.VEHICLE, 3.0, 5.0), obj("a", pb.VEHICLE, -3.0, 5.0)]
    windows.append(window_from_frames(_static(tied)))
    for window in windows:
        tgt = pre.select_targets(window, None)
        planes = window.xy_m.transpose(2, 0, 1)
        off = planes[:, None] - planes.take(tgt, axis=2).transpose(0, 2, 1)[..., None]
        idx, valid = pre._select_nodes(window, off[0] * off[0] + off[1] * off[1], tgt)
        ref_idx, ref_valid = select_nodes_reference(window, tgt, config)
        assert np.array_equal(valid, ref_valid) and np.array_equal(idx[valid], ref_idx[ref_valid])
    ids = [window.track_ids[c] for c in idx[0][valid[0]]]
    assert ids == (["p", "ego", "a", "z"] if config.ego_always_node else ["p", "a", "z"])  # the ego is 36+ m away


def test_social_stgcnn_inputs_are_locations_and_inverse_distance():
    cfg = PreprocessConfig(
        node_features=NodeFeatures.LOCATION,
        edge_weights=EdgeWeights.INVERSE_DISTANCE,
        adjacency_norm=AdjacencyNorm.NONE,
    )
    objects = [obj("p", pb.PEDESTRIAN, 0.0, 5.0), obj("car", pb.VEHICLE, 4.0, 2.0)]
    out = Preprocessor(straight_lane_map(), cfg).prepare_frames(_static(objects), targets=["p"])
    assert out.nodes.shape[-1] == 2
    i = _node(out, "car")
    np.testing.assert_allclose(out.nodes[0, 0, i], [0.2, -0.15])
    assert out.adjacency[0, 0, 0, i] == pytest.approx(1 / 5.0)
    assert out.adjacency[0, 0, i, i] == 0.0


def test_symmetric_normalisation_matches_the_formula():
    a = np.array([[1.0, 0.5, 0.0], [0.5, 1.0, 1.0], [0.0, 1.0, 1.0]])
    deg = a.sum(1)
    expected = a / np.sqrt(np.outer(deg, deg))
    np.testing.assert_allclose(normalise_adjacency(a, AdjacencyNorm.SYMMETRIC), expected)


@pytest.mark.parametrize("cluster_rule", list(TargetEdgeRule), ids=lambda r: r.value)
def test_symmetric_adjacency_equals_normalising_the_raw_one(cluster_rule):
    """prepare builds D^-1/2 A D^-1/2 without materialising A: it must equal normalising the raw A,
    with clusters, targets of different node counts (padding), absent objects and off-road objects."""
    rng = np.random.default_rng(5)
    others = [
        obj(f"o{i}", int(rng.integers(1, 5)), *rng.uniform(-25, 25, 2), yaw=rng.uniform(-3, 3)) for i in range(40)
    ]
    peds = [obj(f"t{i}", pb.PEDESTRIAN, *rng.uniform(-20, 20, 2), yaw=rng.uniform(-3, 3)) for i in range(6)]
    peds.append(obj("far", pb.PEDESTRIAN, 120.0, 4.0))
    frames = _frames([[*peds, *(o for k, o in enumerate(others) if (k + t) % 7)] for t in range(5)])
    raw = Preprocessor(
        straight_lane_map(), PreprocessConfig(adjacency_norm=AdjacencyNorm.NONE, target_edge_rule=cluster_rule)
    )
    sym = Preprocessor(straight_lane_map(), PreprocessConfig(target_edge_rule=cluster_rule))
    a, b = raw.prepare_frames(frames), sym.prepare_frames(frames)
    assert a.num_targets >= 7 and len(set(map(len, a.node_track_ids))) > 1
    np.testing.assert_allclose(
        b.adjacency, normalise_adjacency(a.adjacency, AdjacencyNorm.SYMMETRIC), rtol=1e-6, atol=1e-7
    )
    np.testing.assert_array_equal(b.nodes, a.nodes)


def test_laplacian_normalisation_matches_networkx_convention():
    a = np.array([[1.0, 0.5, 0.0], [0.5, 1.0, 0.0], [0.0, 0.0, 1.0]])
    lap = normalise_adjacency(a, AdjacencyNorm.LAPLACIAN)
    np.testing.assert_allclose(lap, [[1.0, -1.0, 0.0], [-1.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize(
    "config",
    [
        PreprocessConfig(),
        PreprocessConfig(adjacency_norm=AdjacencyNorm.LAPLACIAN),
        PreprocessConfig(
            node_features=NodeFeatures.LOCATION,
            edge_weights=EdgeWeights.INVERSE_DISTANCE,
            adjacency_norm=AdjacencyNorm.LAPLACIAN,
        ),
        PreprocessConfig(node_features=NodeFeatures.LOCATION, edge_weights=EdgeWeights.INVERSE_DISTANCE),
    ],
    ids=["paper", "importance-laplacian", "social-stgcnn", "inverse-distance-symmetric"],
)
def test_a_target_gets_the_same_inputs_bit_for_bit_whoever_shares_its_call(config):
    from graphsim.runtime.preprocessing.tracks import window_from_frames
    from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene

    widths = set()
    for seed in range(3):
        window = window_from_frames([frame_from_proto(f) for f in synthetic_scene(12, 60, 5, seed=seed)])
        pre = Preprocessor(grid_lane_map(), config)
        together = pre.prepare(window, own_widths=True)
        for j, tid in enumerate(together.target_track_ids):
            alone, cut = pre.prepare(window, targets=[tid]), together.target(j)
            widths.add((cut.nodes.shape[2], together.nodes.shape[2]))
            for name in ("nodes", "adjacency", "node_mask", "ped_dynamics", "ego_dynamics"):
                a, b = getattr(cut, name), getattr(alone, name)
                assert a.shape == b.shape and a.tobytes() == b.tobytes(), (seed, tid, name)
    assert any(own < 8 <= padded for own, padded in widths)  # padded across numpy's 8-term sum blocks
