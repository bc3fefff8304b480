"""Road-layout families: each builds a network with the family's traits, crossings and mid-block crossings;
leave-one-family-out splits in the simulator, the manifest and the trainer."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

pytest.importorskip("libsumo")

from graphsim.runtime.apps.cli import main as graphsim_main
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.dataset_manifest import family_split, manifest_family_splits
from graphsim.tools.sim.config import NetworkConfig, SimConfig
from graphsim.tools.sim.families import LayoutFamily
from graphsim.tools.sim.layouts import draw_layout, family_of_scene
from graphsim.tools.sim.mapexport import export_lane_map_counted
from graphsim.tools.sim.network import build_networks
from graphsim.tools.sim.sumonet import LaneKind, read_net
from graphsim.train.data.config import Split
from graphsim.train.data.logs import read_manifest_splits

SMALL = dataclasses.replace(
    NetworkConfig(), grid_columns=(3, 3), grid_rows=(3, 3), spider_circles=(2, 2), random_iterations=(10, 10)
)


def _headings_deg(net) -> np.ndarray:
    """Directions (mod 90 deg) of every carriageway lane segment."""
    out = []
    for ln in net.lanes.values():
        if ln.kind is LaneKind.CARRIAGEWAY:
            d = np.diff(ln.shape_m, axis=0)
            out.append(np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 90.0)
    return np.concatenate(out)


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> dict:
    out = {}
    for family in LayoutFamily:
        d = tmp_path_factory.mktemp(family.value)
        layout = draw_layout(np.random.default_rng([3, 1, 1]), SMALL, family, d, seed=11)
        nets = build_networks(layout.spec, d, seed=11)
        out[family] = (layout, read_net(nets.sim_net), read_net(nets.map_net), nets.sim_net.read_text())
    return out


@pytest.mark.parametrize("family", list(LayoutFamily), ids=lambda f: f.value)
def test_every_family_has_crossings_midblock_crossings_and_a_clean_map(built, family):
    layout, sim, plain, _ = built[family]
    assert layout.family is family and layout.params["midblock_crossings"] >= 1
    crossings = [e for e in sim.edges.values() if e.function == "crossing"]
    assert any(e.edge_id.startswith(":m_") for e in crossings), "mid-block crossings"
    assert any(not e.edge_id.startswith(":m_") for e in crossings), "junction crossings"
    assert any(ln.kind is LaneKind.SIDEWALK for ln in sim.lanes.values())
    lane_map, counts = export_lane_map_counted(plain)
    assert lane_map.lanes and lane_map.drivable_areas
    assert counts.dropped_lanes == 0
    assert "m_" not in str(lane_map)  # the map network has no mid-block split


def test_family_traits(built):
    grid = _headings_deg(built[LayoutFamily.GRID][1])
    assert np.all(np.minimum(grid, 90.0 - grid) < 0.01)  # axis-aligned
    for family in (LayoutFamily.ROTATED_GRID, LayoutFamily.IRREGULAR_GRID, LayoutFamily.SPIDER):
        h = _headings_deg(built[family][1])
        assert np.mean(np.minimum(h, 90.0 - h) > 1.0) > 0.5, family  # mostly off the axes
    irregular = built[LayoutFamily.IRREGULAR_GRID]
    assert irregular[0].params["curved_blocks"] >= 1
    assert max(len(ln.shape_m) for ln in irregular[1].lanes.values() if ln.kind is LaneKind.CARRIAGEWAY) >= 5
    assert "<roundabout " in built[LayoutFamily.ROUNDABOUT][3]
    layout, sim, plain, _ = built[LayoutFamily.ARTERIAL]
    lanes_per_edge = [sum(sim.lanes[lid].kind is LaneKind.CARRIAGEWAY for lid in e.lane_ids)
                      for e in sim.edges.values() if e.function == "normal"]  # fmt: skip
    assert max(lanes_per_edge) >= 2
    types = {j.junction_type for j in sim.junctions.values()}
    assert "traffic_light" in types and "dead_end" in types
    degree = {}
    for e in plain.edges.values():
        if e.function == "normal":
            for n in (e.from_node, e.to_node):
                degree.setdefault(n, set()).add(e.to_node if n == e.from_node else e.from_node)
    assert layout.params["t_junctions"] >= 1 and layout.params["dead_ends"] >= 1
    assert any(len(v) == 3 for k, v in degree.items() if k.startswith("a"))  # a T-junction on the arterial


def test_families_are_assigned_round_robin_and_unknown_ones_are_refused():
    fams = ("spider", "grid", "arterial")
    assert [family_of_scene(fams, i).value for i in range(5)] == ["spider", "grid", "arterial", "spider", "grid"]
    with pytest.raises(GraphsimInputError, match="unknown family 'hexagon'"):
        NetworkConfig(families=("grid", "hexagon"))
    with pytest.raises(GraphsimInputError, match="'test_family': 'spider' is not one of"):
        SimConfig(network=NetworkConfig(families=("grid",)), test_family="spider")


def test_family_split_holds_one_family_out():
    families = ["a", "b", "c", "a", "b", "c", "a", "b", "c", "a"]
    split = family_split(families, "b", (0.7, 0.15, 0.15))
    assert [s for s, f in zip(split, families, strict=True) if f == "b"] == ["test"] * 3
    others = [s for s, f in zip(split, families, strict=True) if f != "b"]
    assert "test" not in others and others.count("val") == 1 and others[-1] == "val"
    with pytest.raises(GraphsimInputError, match="test family 'd' has no scene"):
        family_split(families, "d", (0.7, 0.15, 0.15))


def _tiny(**kw) -> SimConfig:
    network = dataclasses.replace(SMALL, families=("grid", "spider"))
    return SimConfig(scenes=3, seed=2, duration_s=12.0, warmup_s=12.0, egos_per_scene=2, ego_min_route_m=120.0,
                     ego_min_frames=20, network=network, **kw)  # fmt: skip


def test_leave_one_family_out_from_sim_to_the_trainer(tmp_path):
    config = tmp_path / "sim.json"
    from graphsim.runtime.common.configio import to_dict

    config.write_text(json.dumps(to_dict(_tiny())))
    out = tmp_path / "lofo"
    argv = ["sim", "--out", str(out), "--config", str(config), "--test-family", "grid", "--no-progress"]
    assert graphsim_main(argv) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["split_unit"] == "family" and manifest["test_family"] == "grid"
    families = {log["file"]: sc["layout"]["family"] for sc in manifest["scenes"] for log in sc["logs"]}
    assert [sc["layout"]["family"] for sc in manifest["scenes"]] == ["grid", "spider", "grid"]
    assert set(manifest["families"]) == {"grid", "spider"}
    assert manifest["splits"]["test"] == [f for f, fam in families.items() if fam == "grid"]
    assert manifest["splits"]["test"] and all(families[f] == "spider" for f in manifest["splits"]["train"])
    # the trainer reads the recorded split, and re-derives the same one from a by-scene manifest
    assert read_manifest_splits(out) == {f: Split(s) for s, fs in manifest["splits"].items() for f in fs}
    by_scene = dict(manifest, splits={}, split_unit="scene", test_family="")
    assert manifest_family_splits(by_scene, "grid", "m.json") == manifest["splits"]
    spider_out = manifest_family_splits(by_scene, "spider", "m.json")
    assert spider_out["test"] == [f for f, fam in families.items() if fam == "spider"]
    assert read_manifest_splits(out, "spider") == {f: Split(s) for s, fs in spider_out.items() for f in fs}
    with pytest.raises(GraphsimInputError, match="test family 'arterial' has no scene"):
        read_manifest_splits(out, "arterial")


def test_presets_and_family_options(tmp_path):
    import argparse

    from graphsim.tools.sim.cli import add_arguments, config_from_args

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    default = config_from_args(parser.parse_args(["--out", "x"]))
    assert default.network.families == tuple(f.value for f in LayoutFamily) and len(default.network.families) >= 5
    grid = config_from_args(parser.parse_args(["--out", "x", "--preset", "grid"]))
    assert grid.network.families == ("grid",) and grid.scenes == 8
    picked = config_from_args(parser.parse_args(["--out", "x", "--families", "spider,arterial", "--test-family",
                                                 "arterial"]))  # fmt: skip
    assert picked.network.families == ("spider", "arterial") and picked.test_family == "arterial"
    with pytest.raises(GraphsimInputError, match="unknown sim preset 'city'"):
        config_from_args(parser.parse_args(["--out", "x", "--preset", "city"]))
    (tmp_path / "c.json").write_text("{}")
    with pytest.raises(GraphsimInputError, match="--config or --preset"):
        config_from_args(parser.parse_args(["--out", "x", "--preset", "grid", "--config", str(tmp_path / "c.json")]))
