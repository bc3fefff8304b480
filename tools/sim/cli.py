"""``graphsim sim``: generate the simulated benchmark, or record a bring-your-own SUMO scenario."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from graphsim.runtime.common.configio import load_config
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.dataset_manifest import prepare_output_dir
from graphsim.tools.sim.config import SimConfig
from graphsim.tools.sim.presets import preset
from graphsim.tools.sim.runner import load_libsumo
from graphsim.tools.sim.sim_manifest import LOG_SUBDIR


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register ``graphsim sim``'s options."""
    parser.add_argument("--out", required=True, type=Path, help="output directory (logs/ and manifest.json)")
    parser.add_argument("--scenes", type=int, default=None, help="number of generated scenes (default: config)")
    parser.add_argument("--seed", type=int, default=None, help="master seed (default: config, 0)")
    parser.add_argument("--config", type=Path, default=None, help="SimConfig as JSON / YAML (unknown keys rejected)")
    parser.add_argument("--sumocfg", type=Path, default=None, help="record an existing SUMO scenario instead")
    parser.add_argument(
        "--net", type=Path, default=None, help="record a SUMO network (.net.xml[.gz]) with graphsim's generated demand"
    )
    parser.add_argument(
        "--ego-min-crossings", type=int, default=None, help="egos' routes pass at least this many crossings"
    )
    parser.add_argument("--duration", type=float, default=None, help="recorded simulated seconds per scene")
    parser.add_argument("--egos", type=int, default=None, help="most ego vehicles per scene")
    parser.add_argument(
        "--preset", default=None, help="a named SimConfig: 'diverse' (the default benchmark) or 'grid' (grid-only)"
    )
    parser.add_argument(
        "--test-family", default=None, help="leave-one-family-out: this layout family is the whole test split"
    )
    parser.add_argument(
        "--families", default=None, help="comma-separated layout families, assigned round-robin to scenes"
    )
    parser.add_argument("--no-noise", action="store_true", help="no Gaussian position noise (ground-truth positions)")
    parser.add_argument("--no-dropouts", action="store_true", help="no track dropouts")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--overwrite", action="store_true", help="replace the logs and manifest already in --out")
    parser.add_argument(
        "--plot", action="store_true", help="also draw each scene's first log to DIR/plots/*.png (needs matplotlib)"
    )


def config_from_args(args: argparse.Namespace) -> SimConfig:
    """The run's :class:`SimConfig`: the config file (or defaults) with command-line overrides."""
    if args.config is not None and args.preset is not None:
        raise GraphsimInputError("give --config or --preset, not both")
    if args.config is not None:
        config = load_config(SimConfig, args.config)
    else:
        config = preset(args.preset) if args.preset is not None else SimConfig()
    if args.families is not None:
        families = tuple(f.strip() for f in args.families.split(",") if f.strip())
        config = dataclasses.replace(config, network=dataclasses.replace(config.network, families=families))
    overrides = {
        "scenes": args.scenes,
        "seed": args.seed,
        "duration_s": args.duration,
        "egos_per_scene": args.egos,
        "test_family": args.test_family,
        "ego_min_crossings": args.ego_min_crossings,
    }
    config = dataclasses.replace(config, **{k: v for k, v in overrides.items() if v is not None})
    perception = config.perception
    if args.no_noise:
        perception = dataclasses.replace(perception, position_noise=False)
    if args.no_dropouts:
        perception = dataclasses.replace(perception, dropouts=False)
    return dataclasses.replace(config, perception=perception)


def run(args: argparse.Namespace) -> int:
    """Run ``graphsim sim``; prints the manifest's totals as JSON. Exit 1 when no ego log was written."""
    if args.sumocfg is not None and args.net is not None:
        raise GraphsimInputError("give --sumocfg or --net, not both")
    scenario = "--sumocfg" if args.sumocfg is not None else "--net" if args.net is not None else None
    if scenario is not None and args.scenes is not None:
        raise GraphsimInputError(f"--scenes does not apply to {scenario} (a scenario is one scene)")
    if scenario is not None and args.test_family is not None:
        raise GraphsimInputError(f"--test-family does not apply to {scenario} (a scenario has no layout family)")
    load_libsumo()
    config = config_from_args(args)
    if args.net is not None:
        from graphsim.tools.sim.netscenario import SCENARIO_SUBDIR, write_net_scenario

        args.sumocfg = write_net_scenario(args.net, config, args.out / SCENARIO_SUBDIR)
    if args.sumocfg is not None:
        from graphsim.tools.sim.scenario import record_scenario

        manifest = record_scenario(
            args.sumocfg, config, args.out, show_progress=not args.no_progress, overwrite=args.overwrite
        )
        for note in manifest["overrides"]:
            print(f"graphsim sim: {note}", file=sys.stderr)
    else:
        from graphsim.tools.sim.dataset import generate_benchmark

        prepare_output_dir(args.out, args.out / LOG_SUBDIR, args.overwrite)
        manifest = generate_benchmark(config, args.out, show_progress=not args.no_progress)
    if args.plot:
        from graphsim.tools.logplot import plot_log

        for scene in manifest["scenes"]:
            if scene["logs"]:
                log = Path(scene["logs"][0]["file"])
                plot_log(args.out / log, args.out / "plots" / log.with_suffix(".png").name)
    totals = manifest["totals"]
    print(json.dumps(totals, sort_keys=True))
    if totals["logs"] == 0:
        print(
            f"graphsim sim: error: no ego log was written ({totals['discarded_short_logs']} shorter than "
            "ego_min_frames were discarded); record longer or lower ego_min_route_m / ego_min_frames",
            file=sys.stderr,
        )
        return 1
    return 0
