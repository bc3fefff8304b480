"""The generated benchmark: per scene, draw a network and demand, simulate, write ego logs, then the manifest.

Scene ``i`` draws its network and demand from generators seeded by ``(seed, i)`` and seeds
SUMO with a value derived from the same pair, so scenes are independent and reproducible
one by one. The SUMO input files live in a temporary directory; only logs and the manifest
are outputs.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from graphsim.runtime.io.dataset_manifest import removing_new_logs_on_failure, split_of_index, write_manifest
from graphsim.runtime.preprocessing.protocol import ProtocolConfig
from graphsim.tools.sim.config import SimConfig, steps_of
from graphsim.tools.sim.demand import write_demand
from graphsim.tools.sim.layouts import draw_layout, family_of_scene
from graphsim.tools.sim.mapexport import export_lane_map_counted
from graphsim.tools.sim.network import build_networks
from graphsim.tools.sim.runner import RunSpec, run_scenario, sumo_file_args
from graphsim.tools.sim.sim_manifest import LOG_SUBDIR, SceneRecord, build_manifest
from graphsim.tools.sim.sumonet import read_net

# generated demand draws origin / destination pairs blindly (one-way streets can make a trip unroutable:
# SUMO drops it), and a vehicle stuck for two minutes is teleported (and then dropped from the logs)
GENERATED_SCENE_OPTIONS = ("--ignore-route-errors", "true", "--time-to-teleport", "120")


def sumo_seed(seed: int, scene: int) -> int:
    """SUMO's seed for a scene (a 31-bit value derived from the master seed and the index)."""
    return int(np.random.SeedSequence([seed, scene]).generate_state(1)[0] % (2**31 - 1))


def simulate_scene(
    config: SimConfig, scene: int, log_dir: Path, work_dir: Path, bar: tqdm | None = None
) -> SceneRecord:
    """Generate and simulate one scene, writing its logs to ``log_dir``."""
    net_rng = np.random.default_rng([config.seed, scene, 1])
    demand_rng = np.random.default_rng([config.seed, scene, 2])
    s_seed = sumo_seed(config.seed, scene)
    family = family_of_scene(config.network.families, scene)
    layout = draw_layout(net_rng, config.network, family, work_dir, s_seed)
    nets = build_networks(layout.spec, work_dir, s_seed)
    sim_net = read_net(nets.sim_net)
    end_s = config.warmup_s + config.duration_s
    routes, additional = write_demand(demand_rng, sim_net, config.demand, end_s, work_dir)
    spec = RunSpec(
        sumo_args=(*sumo_file_args(nets.sim_net, [routes], [additional]), *GENERATED_SCENE_OPTIONS),
        begin_s=config.warmup_s,
        end_s=end_s,
        max_egos=config.egos_per_scene,
        ego_min_route_m=config.ego_min_route_m,
        ego_min_frames=config.ego_min_frames,
        seed=s_seed,
        log_dir=log_dir,
        log_prefix=f"scene{scene:03d}",
        perception=config.perception,
        labels=config.labels,
        ego_min_crossings=config.ego_min_crossings,
    )
    lane_map, geometry = export_lane_map_counted(read_net(nets.map_net))
    result = run_scenario(spec, sim_net, lane_map, progress=None if bar is None else bar.update)
    return SceneRecord(
        scene=scene,
        split=split_of_index(scene, config.scenes, config.split),
        seed=config.seed,
        sumo_seed=s_seed,
        result=result,
        log_subdir=LOG_SUBDIR,
        layout={"family": layout.family.value, "params": layout.params},
        map_geometry=geometry.as_dict(),
    )


def generate_benchmark(config: SimConfig, out_dir: Path, show_progress: bool = True) -> dict:
    """Generate the whole benchmark into ``out_dir`` (logs under ``logs/``, ``manifest.json``).

    A failure removes the logs this run wrote; the manifest is written last.

    Returns:
        The manifest.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    log_dir = out_dir / LOG_SUBDIR
    records = []
    total_steps = config.scenes * steps_of(config.warmup_s + config.duration_s)
    log_dir.mkdir(parents=True, exist_ok=True)
    with (
        removing_new_logs_on_failure(log_dir),
        tqdm(total=total_steps, unit="step", disable=not show_progress, desc="graphsim sim") as bar,
    ):
        for scene in range(config.scenes):
            bar.set_postfix_str(f"scene {scene + 1}/{config.scenes}")
            with tempfile.TemporaryDirectory(prefix="graphsim-sim-") as tmp:
                records.append(simulate_scene(config, scene, log_dir, Path(tmp), bar))
    manifest = build_manifest(records, config, ProtocolConfig())
    write_manifest(out_dir, manifest)
    return manifest
