"""Bring-your-own SUMO networks: an OSM-style import, every network shipped in the SUMO packages and the
real-city networks (when the shared data folder beside the checkout has them) export clean maps, the runtime
survives their raw degenerate geometry, and ``--net`` scenarios go sim -> annotate -> eval -> train without a
refusal."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("libsumo")

from graphsim.runtime.apps.cli import main as graphsim_main
from graphsim.runtime.io.mcap_log import LogWriter, iter_tracks, read_labels, read_map
from graphsim.runtime.lanes import LaneIndex
from graphsim.runtime.proto import pb
from graphsim.tools.sim.mapexport import export_lane_map_counted
from graphsim.tools.sim.sumonet import LaneKind, read_net

from .osmnet import build_osm_network

SUMO_ROOT = Path(__import__("sumo").__file__).parent
INSTALLED = sorted({p.resolve() for p in SUMO_ROOT.rglob("*.net.xml*")})
CITY_DIR = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "sumo-networks"
CITIES = sorted(CITY_DIR.glob("*.net.xml*")) if CITY_DIR.is_dir() else []


def _raw_map(net) -> pb.LaneMap:
    """The clean export plus every junction outline exactly as SUMO gives it (what a naive converter writes)."""
    lane_map, _ = export_lane_map_counted(net)
    for jid, j in sorted(net.junctions.items()):
        lane_map.drivable_areas.add(id=f"raw:{jid}", points=[pb.Point2(x=x, y=y) for x, y in j.shape_m])
    return lane_map


def _check_network(path: Path) -> None:
    net = read_net(path)
    lane_map, counts = export_lane_map_counted(net)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the export leaves nothing for the runtime to drop
        LaneIndex.from_proto(lane_map)
    road = sum(ln.kind in (LaneKind.CARRIAGEWAY, LaneKind.JUNCTION_CARRIAGEWAY) for ln in net.lanes.values())
    assert len(lane_map.lanes) == road - counts.dropped_lanes
    raw = _raw_map(net)
    degenerate = sum(len({(p.x, p.y) for p in poly.points}) < 3 for poly in raw.drivable_areas)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        index = LaneIndex.from_proto(raw)
    assert len(caught) == (1 if index.dropped_geometry.total else 0)
    assert index.dropped_geometry.drivable_areas >= degenerate


def test_osm_import_has_a_two_point_dead_end_that_export_and_runtime_drop(tmp_path):
    net = read_net(build_osm_network(tmp_path))
    dead_ends = [j for j in net.junctions.values() if j.junction_type == "dead_end"]
    assert dead_ends and min(len(j.shape_m) for j in dead_ends) == 2
    assert any(e.function == "crossing" for e in net.edges.values())
    _, counts = export_lane_map_counted(net)
    assert counts.dropped_polygons >= 1
    _check_network(tmp_path / "osm.net.xml")


@pytest.mark.parametrize(
    "path",
    [pytest.param(p, marks=pytest.mark.slow) if p.stat().st_size > 2_000_000 else p for p in INSTALLED],
    ids=[p.relative_to(SUMO_ROOT).as_posix() for p in INSTALLED],
)
def test_every_installed_sumo_network_exports_and_indexes(path):
    _check_network(path)


@pytest.mark.skipif(not CITIES, reason="the real-city networks live in ../shared (absent in this checkout)")
@pytest.mark.parametrize("path", CITIES, ids=[p.name for p in CITIES])
def test_real_city_networks_export_and_index(path):
    """And build the kerb and crosswalk outlines the map-context models read (a city's thousands of
    drivable-area polygons once exhausted memory there): at least 95 % of the midpoints of the lanes'
    centreline segments are on the road with a kerb within 30 m, typically more than half a metre away
    (a centreline's ends lie on its polygon's outline, and junction lanes cut some corners)."""
    _check_network(path)
    lane_map, _ = export_lane_map_counted(read_net(path))
    index = LaneIndex.from_proto(lane_map)
    index.prepare_map_context(30.0)
    lines = [np.array([(p.x, p.y) for p in lane.centerline]) for lane in lane_map.lanes]
    mid = np.concatenate([(line[1:] + line[:-1]) / 2 for line in lines])
    assert index.is_drivable(mid).mean() > 0.95
    kerb_m = index.kerb_distance_m(mid, 30.0)
    assert np.isfinite(kerb_m).mean() > 0.95 and np.median(kerb_m[np.isfinite(kerb_m)]) > 0.5


def _rewrite_with_raw_map(src: Path, dst: Path, net) -> None:
    """``src`` with its map replaced by the raw one (degenerate dead-end outline included)."""
    writer = LogWriter(dst, metadata={"generator": "graphsim tests"})
    frames = list(iter_tracks(src))
    writer.write_map(_raw_map(net), frames[0].timestamp_ns)
    for msg in frames:
        writer.write_tracks(msg)
    writer.write_labels(read_labels(src), frames[-1].timestamp_ns)
    writer.close()


def test_net_scenario_runs_sim_annotate_eval_train_without_a_refusal(tmp_path, capsys):
    net_path = build_osm_network(tmp_path / "osm")
    config = tmp_path / "sim.json"
    config.write_text(json.dumps({"warmup_s": 5.0, "duration_s": 30.0, "ego_min_route_m": 150.0,
                                  "ego_min_frames": 20}))  # fmt: skip
    out = tmp_path / "data"
    argv = ["sim", "--net", str(net_path), "--out", str(out), "--config", str(config), "--egos", "3", "--no-progress"]
    assert graphsim_main(argv) == 0
    totals = json.loads(capsys.readouterr().out)
    assert totals["logs"] >= 2 and totals["map_geometry"]["dropped_polygons"] >= 1
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["scenario"] == "generated.sumocfg" and manifest["split_unit"] == "log"
    logs = sorted((out / "logs").glob("*.mcap"))
    assert all(read_map(p).drivable_areas for p in logs)
    # a log carrying the raw SUMO outlines (a 2-point dead end) is annotated too: dropped, counted, not refused
    raw_log = tmp_path / "raw" / "raw.mcap"
    raw_log.parent.mkdir()
    _rewrite_with_raw_map(logs[0], raw_log, read_net(net_path))
    assert graphsim_main(["annotate", *map(str, logs), str(raw_log), "-o", str(tmp_path / "ann"), "--json",
                          "--no-progress"]) == 0  # fmt: skip
    summary = json.loads(capsys.readouterr().out)
    assert not summary["failures"] and summary["frames"] > 0
    assert summary["dropped_geometry"]["drivable_areas"] >= 1
    onnx = Path(__import__("graphsim.runtime", fromlist=["x"]).__file__).parent / "models" / "graphsim_default.onnx"
    assert graphsim_main(["eval", str(onnx), "--data", str(out), "--split", "all", "--no-cache", "--no-progress",
                          "--out", str(tmp_path / "eval.json")]) == 0  # fmt: skip
    assert json.loads((tmp_path / "eval.json").read_text())["metrics"]["num_samples"] > 0
    capsys.readouterr()
    assert graphsim_main(["train", "--data", str(out), "--out", str(tmp_path / "run"), "--model", "logreg",
                          "--no-cache", "--no-progress"]) == 0  # fmt: skip


@pytest.mark.parametrize(("min_crossings", "egos"), [(0, 1), (2, 1), (3, 0)])
def test_ego_min_crossings_keeps_only_routes_passing_enough_crossings(tmp_path, min_crossings, egos):
    from graphsim.tools.sim.runner import RunSpec, route_crossing_counts, run_scenario, sumo_file_args

    from .scenes import build_junction

    net_path, routes = build_junction(tmp_path)
    net = read_net(net_path)
    counts = route_crossing_counts(net)
    # the ego drives WJ JE: one crossing over each arm it uses
    assert counts["WJ"] == 1 and counts["JE"] == 1
    spec = RunSpec(sumo_args=sumo_file_args(net_path, [routes], []), begin_s=0.0, end_s=15.0, max_egos=1,
                   ego_min_route_m=100.0, ego_min_frames=10, seed=1, log_dir=tmp_path / "logs", log_prefix="j",
                   ego_min_crossings=min_crossings)  # fmt: skip
    result = run_scenario(spec, net, export_lane_map_counted(net)[0])
    assert len(result.logs) == egos


def test_sumocfg_times_in_clock_notation_are_read(tmp_path):
    from graphsim.runtime.common.errors import GraphsimInputError
    from graphsim.tools.sim.scenario import parse_sumo_time_s, read_sumocfg

    from .scenes import write_sumocfg

    assert parse_sumo_time_s("90.5") == 90.5 and parse_sumo_time_s("15:0:0") == 54000.0
    assert parse_sumo_time_s("1:2:03:04.5") == 86400 + 7200 + 184.5
    cfg = write_sumocfg(tmp_path)
    cfg.write_text(cfg.read_text().replace('<begin value="0"/>', '<begin value="0:0:5"/>'))
    assert read_sumocfg(cfg).begin_s == 5.0
    cfg.write_text(cfg.read_text().replace('<begin value="0:0:5"/>', '<begin value="5:00"/>'))
    with pytest.raises(GraphsimInputError, match=r"option 'begin' is not a time \(seconds or h:m:s\): '5:00'"):
        read_sumocfg(cfg)
