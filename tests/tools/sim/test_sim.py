"""The SUMO simulator end to end on tiny scenes: labels, conventions, map export, determinism, decoding."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("libsumo")

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from graphsim.runtime.apps.cli import main as graphsim_main
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.mcap_log import (
    TOPIC_LABELS,
    TOPIC_MAP,
    TOPIC_TRACKS,
    iter_log,
    iter_tracks,
    read_labels,
    read_map,
)
from graphsim.runtime.lanes import LaneIndex
from graphsim.runtime.preprocessing.tracks import frame_from_proto
from graphsim.runtime.proto import pb
from graphsim.tools.dataset.labeling import derive_labels
from graphsim.tools.sim.config import DemandConfig, NetworkConfig, PerceptionConfig, SimConfig
from graphsim.tools.sim.conventions import box_centre, yaw_from_compass
from graphsim.tools.sim.dataset import generate_benchmark
from graphsim.tools.sim.mapexport import export_lane_map
from graphsim.tools.sim.network import build_networks, draw_network
from graphsim.tools.sim.runner import RunSpec, run_scenario, sumo_file_args
from graphsim.tools.sim.scenario import read_sumocfg
from graphsim.tools.sim.sumonet import LaneKind, read_net
from graphsim.train.data.config import Split
from tests.runtime.io.test_dataset_manifest import assert_trainer_reads_manifest

from .scenes import build_junction, write_sumocfg

GROUND_TRUTH = PerceptionConfig(position_noise=False, dropouts=False)
END_S = 40.0


@pytest.fixture(scope="module")
def junction(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The hand-built junction scenario, recorded once with ground-truth perception."""
    d = tmp_path_factory.mktemp("junction")
    net_path, routes = build_junction(d)
    net = read_net(net_path)
    spec = RunSpec(
        sumo_args=sumo_file_args(net_path, [routes], []),
        begin_s=0.0,
        end_s=END_S,
        max_egos=1,
        ego_min_route_m=100.0,
        ego_min_frames=10,
        seed=1,
        log_dir=d / "logs",
        log_prefix="junction",
        perception=GROUND_TRUTH,
    )
    result = run_scenario(spec, net, export_lane_map(net))
    assert len(result.logs) == 1
    log = d / "logs" / result.logs[0].file
    labels = {p.track_id: p for p in read_labels(log).pedestrians}
    return {
        "dir": d,
        "net_path": net_path,
        "routes": routes,
        "net": net,
        "log": log,
        "labels": labels,
        "result": result,
    }


def test_pedestrian_crossing_in_front_of_the_ego_is_positive(junction):
    label = junction["labels"]["ped:cross_front"]
    assert label.crossing
    assert label.front_view_start_ns <= label.crossing_start_ns <= label.crossing_end_ns <= label.front_view_end_ns
    # the crossing starts while the ego is still approaching J (its box centre west of the crossing)
    ego_x = {f.timestamp_ns: f.ego.x for f in iter_tracks(junction["log"])}
    assert ego_x[label.crossing_start_ns] < 95.0


def test_crossing_a_road_the_ego_never_takes_is_negative(junction):
    label = junction["labels"]["ped:cross_side"]
    assert not label.crossing and label.crossing_start_ns == 0
    assert label.front_view_end_ns > label.front_view_start_ns > 0  # it was in view, so it is a real negative


def test_crossing_behind_the_ego_is_negative(junction):
    label = junction["labels"]["ped:cross_behind"]
    assert not label.crossing and label.front_view_start_ns > 0
    # it did step onto the west-arm crossing, after the ego had passed it
    on_crossing = _first_time_on(junction, "cross_behind", lambda road: road.startswith(":J_c"))
    assert on_crossing is not None and on_crossing > label.front_view_end_ns


def test_curb_stander_is_negative(junction):
    label = junction["labels"]["ped:curb"]
    assert not label.crossing and label.front_view_start_ns > 0


def test_manifest_counts_match_the_labels(junction):
    summary = junction["result"].logs[0]
    assert summary.labelled_pedestrians == len(junction["labels"]) == 4
    assert summary.pedestrians == len({o.track_id for f in iter_tracks(junction["log"]) for o in f.objects
                                       if o.category == pb.PEDESTRIAN}) >= 4  # fmt: skip
    assert summary.crossing_pedestrians == 1
    assert summary.positive_windows > 0 and summary.negative_windows > 0


def test_converters_geometric_rule_agrees_with_the_sumo_rule(junction):
    """The converters' label rule (geometry, future trajectory as route) on the simulated log gives the same flags."""
    log = junction["log"]
    frames = list(iter_tracks(log))
    stamps = np.array([f.timestamp_ns for f in frames], dtype=np.int64)
    ids = sorted({o.track_id for f in frames for o in f.objects if o.category == pb.PEDESTRIAN})
    row = {tid: i for i, tid in enumerate(ids)}
    present = np.zeros((len(ids), len(frames)), dtype=bool)
    xy = np.zeros((len(ids), len(frames), 2))
    for k, f in enumerate(frames):
        for o in f.objects:
            if o.track_id in row:
                present[row[o.track_id], k] = True
                xy[row[o.track_id], k] = (o.x, o.y)
    derived = derive_labels(
        stamps,
        np.array([(f.ego.x, f.ego.y) for f in frames]),
        np.array([f.ego.yaw for f in frames]),
        frames[0].ego.length,
        ids,
        present,
        xy,
        LaneIndex.from_proto(read_map(log)),
    )
    geometric = {p.track_id: p for p in derived}
    assert {tid: p.crossing for tid, p in geometric.items()} == {
        tid: p.crossing for tid, p in junction["labels"].items()
    }
    # the same front-view sector code, so the same front-view spans
    for tid, label in junction["labels"].items():
        assert (geometric[tid].front_view_start_ns, geometric[tid].front_view_end_ns) == (
            label.front_view_start_ns,
            label.front_view_end_ns,
        )
    # SUMO's junction outline (the exported drivable area) includes the corner walking areas, so the
    # geometric crossing starts earlier, when the pedestrian reaches the corner (see docs/data.md)
    sumo, geo = junction["labels"]["ped:cross_front"], geometric["ped:cross_front"]
    assert geo.crossing_start_ns <= sumo.crossing_start_ns <= sumo.crossing_end_ns <= geo.crossing_end_ns


def _first_time_on(junction: dict, person: str, predicate) -> int | None:
    """Replays the scenario in libsumo and returns the first time (ns) the person's road satisfies ``predicate``."""
    import libsumo

    libsumo.start(["sumo", "-n", str(junction["net_path"]), "-r", str(junction["routes"]), "--step-length", "0.1",
                   "--seed", "1", "--no-step-log", "true", "--no-warnings", "true", "--end", str(END_S)])  # fmt: skip
    try:
        while libsumo.simulation.getTime() < END_S:
            libsumo.simulationStep()
            if person in libsumo.person.getIDList() and predicate(libsumo.person.getRoadID(person)):
                return round(libsumo.simulation.getTime() * 1e9)
    finally:
        libsumo.close()
    return None


def test_car_driving_east_has_yaw_zero_and_box_centre_half_a_length_behind(junction):
    import libsumo

    libsumo.start(["sumo", "-n", str(junction["net_path"]), "-r", str(junction["routes"]), "--step-length", "0.1",
                   "--seed", "1", "--no-step-log", "true", "--no-warnings", "true",
                   "--collision.action", "warn", "--collision.check-junctions", "true"])  # fmt: skip
    truth = {}
    try:
        for _ in range(100):
            libsumo.simulationStep()
            if "ego" in libsumo.vehicle.getIDList():
                t_ns = round(libsumo.simulation.getTime() * 1e9)
                truth[t_ns] = (libsumo.vehicle.getPosition("ego"), libsumo.vehicle.getAngle("ego"))
    finally:
        libsumo.close()
    compared = 0
    for frame in iter_tracks(junction["log"]):
        if frame.timestamp_ns in truth:
            (fx, fy), angle = truth[frame.timestamp_ns]
            assert angle == pytest.approx(90.0)  # SUMO: compass degrees, east = 90
            assert frame.ego.yaw == pytest.approx(0.0, abs=1e-6)
            assert frame.ego.x == pytest.approx(fx - 4.5 / 2, abs=1e-3)
            assert frame.ego.y == pytest.approx(fy, abs=1e-3)
            assert (frame.ego.length, frame.ego.width, frame.ego.height) == (4.5, 1.8, 1.5)
            compared += 1
    assert compared > 50


def test_yaw_and_box_centre_conventions():
    np.testing.assert_allclose(yaw_from_compass(np.array([90.0, 0.0, 180.0, 270.0, 45.0])),
                               [0.0, math.pi / 2, -math.pi / 2, -math.pi, math.pi / 4], atol=1e-12)  # fmt: skip
    north = box_centre(np.array([[10.0, 20.0]]), np.array([math.pi / 2]), np.array([4.0]))
    np.testing.assert_allclose(north, [[10.0, 18.0]], atol=1e-12)


def test_demand_config_rejects_a_negative_rate_by_name():
    with pytest.raises(GraphsimInputError, match=r"^sim config 'parked_per_edge' must be >= 0, got -0.5$"):
        DemandConfig(parked_per_edge=-0.5)
    assert DemandConfig(car_rate_per_s=0.0).car_rate_per_s == 0.0  # no cars is allowed


def test_exported_centrelines_follow_sumo_lane_shapes_and_direction(junction):
    import sumolib

    ref = sumolib.net.readNet(str(junction["net_path"]), withInternal=True)
    lane_map = read_map(junction["log"])
    assert lane_map is not None
    exported = {lane.id: lane for lane in lane_map.lanes}
    road_lanes = {
        ln.getID() for e in ref.getEdges(withInternal=True) for ln in e.getLanes()
        if ln.allows("passenger") and e.getFunction() in ("", "internal")
    }  # fmt: skip
    assert set(exported) == road_lanes
    for lane_id, lane in exported.items():
        shape = np.array(ref.getLane(lane_id).getShape())
        points = np.array([(p.x, p.y) for p in lane.centerline])
        np.testing.assert_allclose(points, shape, atol=1e-3)
        assert lane.width == pytest.approx(ref.getLane(lane_id).getWidth())
    # direction: WJ runs west to east and its successors continue through J
    wj = exported["WJ_1"]
    assert wj.centerline[-1].x > wj.centerline[0].x
    assert wj.successors and all(s.startswith(":J_") for s in wj.successors)
    assert all("WJ_1" in exported[s].predecessors for s in wj.successors)
    # sidewalks, crossings and walking areas are not lanes; the unsignalised crossings are no crosswalks
    kinds = {junction["net"].lanes[lid].kind for lid in exported}
    assert kinds == {LaneKind.CARRIAGEWAY, LaneKind.JUNCTION_CARRIAGEWAY}
    assert len(lane_map.crosswalks) == 0
    assert len(lane_map.drivable_areas) == 8 + 1  # eight carriageway edges and junction J


def test_generated_map_hides_midblock_crossings(tmp_path):
    cfg = dataclasses.replace(NetworkConfig(), midblock_prob=1.0, midblock_min_block_m=30.0, traffic_light_prob=1.0)
    spec = draw_network(np.random.default_rng(5), cfg)
    nets = build_networks(spec, tmp_path, seed=5)
    sim, plain = read_net(nets.sim_net), read_net(nets.map_net)
    mids = [n for n in sim.junctions if n.startswith("m_")]
    assert mids, "the simulation network must have mid-block crossings"
    mid_crossings = [e for e in sim.edges.values() if e.function == "crossing" and e.edge_id.startswith(":m_")]
    assert mid_crossings
    lane_map = export_lane_map(plain)
    text = str(lane_map)
    assert "m_" not in text  # no lane, successor or polygon id mentions a split node
    ends = np.array([[p.x, p.y] for lane in lane_map.lanes for p in (lane.centerline[0], lane.centerline[-1])])
    polygon_points = np.array([[p.x, p.y] for poly in [*lane_map.drivable_areas, *lane_map.crosswalks]
                               for p in poly.points])  # fmt: skip
    for m in mids:
        centre = sim.junctions[m].shape_m.mean(axis=0)
        # no lane ends, and no polygon corner lies, at a mid-block crossing
        assert np.min(np.linalg.norm(ends - centre, axis=1)) > 8.0
        assert np.min(np.linalg.norm(polygon_points - centre, axis=1)) > 8.0
    # what is exported: signalised crossings only, never walking areas
    assert lane_map.crosswalks
    assert all(p.id.startswith("crossing::n") for p in lane_map.crosswalks)
    kinds = {sim.lanes[lid].kind for lid in sim.lanes}
    assert LaneKind.WALKING_AREA in kinds and LaneKind.SIDEWALK in kinds


def _tiny_config(seed: int = 4) -> SimConfig:
    """Two tiny scenes: a curved, sheared, rotated grid and a netgenerate spider network."""
    return SimConfig(
        scenes=2,
        seed=seed,
        duration_s=12.0,
        warmup_s=12.0,
        egos_per_scene=2,
        ego_min_route_m=150.0,
        ego_min_frames=20,
        network=dataclasses.replace(
            NetworkConfig(),
            families=("irregular_grid", "spider"),
            grid_columns=(3, 3),
            grid_rows=(3, 3),
            block_length_m=(60.0, 80.0),
            spider_circles=(2, 2),
        ),
    )


def test_same_arguments_give_byte_identical_files(tmp_path):
    a = generate_benchmark(_tiny_config(), tmp_path / "a", show_progress=False)
    b = generate_benchmark(_tiny_config(), tmp_path / "b", show_progress=False)
    assert a == b
    files_a = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    assert files_a == files_b and len(files_a) >= 2
    for rel in files_a:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    manifest = json.loads((tmp_path / "a" / "manifest.json").read_text())
    assert manifest["totals"]["logs"] == len(files_a) - 1
    splits = assert_trainer_reads_manifest(tmp_path / "a")
    # two scenes: the first trains, the second tests (split by scene)
    by_scene = {log["file"]: Split(sc["split"]) for sc in manifest["scenes"] for log in sc["logs"]}
    assert splits == by_scene and set(splits.values()) == {Split.TRAIN, Split.TEST}
    assert manifest["files"] == sorted(splits) and manifest["split_unit"] == "scene"
    assert [sc["layout"]["family"] for sc in manifest["scenes"]] == ["irregular_grid", "spider"]
    assert manifest["scenes"][0]["layout"]["params"]["curved_blocks"] >= 1
    # and the logs decode through the foundation's reader and mcap-protobuf-support's decoder
    for rel in files_a:
        if rel.suffix == ".mcap":
            _check_decodes(tmp_path / "a" / rel)


def _check_decodes(path: Path) -> None:
    ours = [(m.topic, m.log_time_ns, m.message.SerializeToString(deterministic=True)) for m in iter_log(path)]
    with open(path, "rb") as f:
        theirs = [
            (channel.topic, message.log_time, decoded.SerializeToString(deterministic=True))
            for _, channel, message, decoded in make_reader(
                f, decoder_factories=[DecoderFactory()]
            ).iter_decoded_messages()
        ]
    assert ours == theirs
    topics = [t for t, _, _ in ours]
    assert topics[0] == TOPIC_MAP and topics[-1] == TOPIC_LABELS
    assert topics.count(TOPIC_MAP) == 1 and topics.count(TOPIC_LABELS) == 1
    times = [t for _, t, _ in ours]
    assert times == sorted(times)
    frames = [frame_from_proto(m) for m in iter_tracks(path)]
    stamps = np.array([f.timestamp_ns for f in frames])
    np.testing.assert_array_equal(np.diff(stamps), 100_000_000)  # 10 Hz
    assert topics.count(TOPIC_TRACKS) == len(frames)


def test_sumocfg_scenario_is_recorded_with_stated_overrides(tmp_path, capsys):
    cfg = write_sumocfg(tmp_path / "scenario", end_s=30.0, step_s=0.2)
    out = tmp_path / "out"
    config = tmp_path / "sim.json"  # the ego departs at 0 s on a 200 m route
    config.write_text(json.dumps({"warmup_s": 0.0, "ego_min_route_m": 100.0}))
    argv = ["sim", "--sumocfg", str(cfg), "--out", str(out), "--config", str(config), "--egos", "1", "--no-progress"]
    code = graphsim_main(argv)
    assert code == 0
    err = capsys.readouterr().err
    assert "step-length 0.2 s overridden to 0.1 s" in err
    manifest = json.loads((out / "manifest.json").read_text())
    assert any("step-length 0.2 s overridden" in note for note in manifest["overrides"])
    (log,) = manifest["scenes"][0]["logs"]
    # a scenario is one scene: its ego logs are split one by one (a single one trains)
    assert manifest["split_unit"] == "log" and log["split"] == "train"
    assert assert_trainer_reads_manifest(out) == {log["file"]: Split.TRAIN}
    labels = {p.track_id: p.crossing for p in read_labels(out / log["file"]).pedestrians}
    assert labels["ped:cross_front"] and not labels["ped:cross_side"]
    _check_decodes(out / log["file"])


def test_sumocfg_missing_file_is_a_clear_error(tmp_path):
    cfg = write_sumocfg(tmp_path)
    (tmp_path / "routes.rou.xml").unlink()
    with pytest.raises(GraphsimInputError, match=r"route-files.*routes\.rou\.xml.*does not exist"):
        read_sumocfg(cfg)
    assert graphsim_main(["sim", "--sumocfg", str(cfg), "--out", str(tmp_path / "out"), "--no-progress"]) == 2


def test_malformed_network_is_a_clear_error_before_sumo_sees_it(tmp_path):
    cfg = write_sumocfg(tmp_path)
    net = tmp_path / "junction.net.xml"
    text = net.read_text()
    # SUMO itself crashes (segfault) on a normal edge without from / to
    net.write_text(text.replace(' from="W"', "", 1))
    with pytest.raises(GraphsimInputError, match=r"junction\.net\.xml: edge '[^']+': missing attribute 'from'"):
        read_net(net)
    assert graphsim_main(["sim", "--sumocfg", str(cfg), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    assert not (tmp_path / "out").exists()  # checked before the output folder is touched
    net.write_text(text.replace('length="', 'length="x', 1))
    with pytest.raises(GraphsimInputError, match=r"lane '[^']+': attribute 'length' is not a number"):
        read_net(net)


def test_bundled_demo_log_is_reproduced_by_the_demo_generator(tmp_path):
    from graphsim.tools.demo.demo import bundled_demo_log
    from graphsim.tools.sim.demo_scene import write_demo_log

    bundled = bundled_demo_log()
    fresh = write_demo_log(tmp_path / "demo.mcap")
    assert fresh.read_bytes() == bundled.read_bytes(), (
        "regenerate: python -m graphsim.tools.sim.demo_scene runtime/data/demo.mcap"
    )
    assert bundled.stat().st_size < 1_000_000
    _check_decodes(bundled)
    assert any(p.crossing for p in read_labels(bundled).pedestrians)


def test_plot_draws_a_png_of_a_log(junction, tmp_path):
    pytest.importorskip("matplotlib")
    from graphsim.tools.logplot import plot_log

    png = plot_log(junction["log"], tmp_path / "junction.png")
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_an_existing_dataset_is_not_silently_mixed_with_a_new_one(tmp_path):
    cfg = write_sumocfg(tmp_path / "scenario", end_s=30.0, step_s=0.1)
    config = tmp_path / "sim.json"
    config.write_text(json.dumps({"warmup_s": 0.0, "ego_min_route_m": 100.0}))
    out = tmp_path / "out"
    argv = ["sim", "--sumocfg", str(cfg), "--out", str(out), "--config", str(config), "--no-progress"]
    assert graphsim_main(argv) == 0
    assert graphsim_main(argv) == 2  # refuses: the directory already holds logs and a manifest
    assert graphsim_main([*argv, "--overwrite"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert sorted(p.name for p in (out / "logs").glob("*.mcap")) == sorted(
        Path(log["file"]).name for log in manifest["scenes"][0]["logs"]
    )
    assert not any("step-length" in note for note in manifest["overrides"])  # 0.1 s needs no override
