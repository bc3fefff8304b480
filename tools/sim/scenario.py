"""Bring your own SUMO scenario: record an existing ``.sumocfg`` the way generated scenes are recorded.

SUMO runs the configuration itself (``-c FILE``), so its network, route and additional files
and its other settings are honoured; graphsim checks the files it names exist and overrides
only what recording needs, each override stated in the manifest's ``overrides`` (and printed):
the step length (always 0.1 s), the seed, the end time when the file gives none, and
collision handling (warn and count rather than teleport). Output files the configuration asks
SUMO for are written as SUMO would write them.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.dataset_manifest import prepare_output_dir, removing_new_logs_on_failure, write_manifest
from graphsim.runtime.preprocessing.protocol import ProtocolConfig
from graphsim.tools.sim.config import STEP_LENGTH_S, SimConfig, steps_of
from graphsim.tools.sim.mapexport import export_lane_map_counted
from graphsim.tools.sim.runner import RECORDING_OPTIONS, RunSpec, run_scenario
from graphsim.tools.sim.sim_manifest import LOG_SUBDIR, SceneRecord, build_manifest
from graphsim.tools.sim.sumonet import read_net


@dataclass(frozen=True)
class ScenarioFiles:
    """What a ``.sumocfg`` names (paths resolved against its directory).

    Attributes:
        config_path: The ``.sumocfg``.
        net: Its network.
        routes: Its route files.
        additional: Its additional files.
        begin_s: Its begin time (0 when absent), s.
        end_s: Its end time, or ``None`` when absent.
        step_length_s: Its step length, or ``None`` when absent.
    """

    config_path: Path
    net: Path
    routes: tuple[Path, ...]
    additional: tuple[Path, ...]
    begin_s: float
    end_s: float | None
    step_length_s: float | None


def _value(root: ET.Element, key: str) -> str | None:
    el = root.find(f".//{key}")
    return None if el is None else el.get("value")


def parse_sumo_time_s(text: str) -> float:
    """A SUMO time value in seconds: ``"90.5"``, or clock notation ``"h:m:s"`` / ``"d:h:m:s"``.

    Raises:
        ValueError: Neither.
    """
    parts = text.strip().split(":")
    if len(parts) == 1:
        return float(parts[0])
    if len(parts) not in (3, 4):
        raise ValueError(text)
    weights = (86400.0, 3600.0, 60.0, 1.0)[4 - len(parts) :]
    return sum(w * float(p) for w, p in zip(weights, parts, strict=True))


def _time(root: ET.Element, key: str, path: Path) -> float | None:
    text = _value(root, key)
    if text is None:
        return None
    try:
        return parse_sumo_time_s(text)
    except ValueError as exc:
        raise GraphsimInputError(f"{path}: option '{key}' is not a time (seconds or h:m:s): {text!r}") from exc


def _files(root: ET.Element, key: str, path: Path) -> tuple[Path, ...]:
    text = _value(root, key)
    if not text:
        return ()
    out = []
    for name in text.replace(",", " ").split():
        p = Path(name) if Path(name).is_absolute() else path.parent / name
        if not p.is_file():
            raise GraphsimInputError(f"{path}: option '{key}' names '{name}', which does not exist ({p})")
        out.append(p)
    return tuple(out)


def read_sumocfg(path: str | Path) -> ScenarioFiles:
    """Parse and check a ``.sumocfg``.

    Raises:
        GraphsimInputError: The file is unreadable, not a SUMO configuration, names no network,
            or names a file that does not exist; the message names the file and the option.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise GraphsimInputError(f"{path}: cannot read SUMO configuration: {exc}") from exc
    if root.tag not in ("configuration", "sumoConfiguration"):
        raise GraphsimInputError(f"{path}: not a SUMO configuration (root element '{root.tag}')")
    nets = _files(root, "net-file", path)
    if len(nets) != 1:
        raise GraphsimInputError(f"{path}: option 'net-file' must name exactly one network, got {len(nets)}")
    return ScenarioFiles(
        config_path=path,
        net=nets[0],
        routes=_files(root, "route-files", path),
        additional=_files(root, "additional-files", path),
        begin_s=_time(root, "begin", path) or 0.0,
        end_s=_time(root, "end", path),
        step_length_s=_time(root, "step-length", path),
    )


def overrides_of(files: ScenarioFiles, config: SimConfig, end_s: float) -> list[str]:
    """The settings recording changes in a scenario, as sentences for the user and the manifest."""
    notes = []
    if files.step_length_s is not None and abs(files.step_length_s - STEP_LENGTH_S) > 1e-9:
        notes.append(
            f"{files.config_path.name}: step-length {files.step_length_s} s overridden to {STEP_LENGTH_S} s "
            "(logs are 10 Hz)"
        )
    notes.append(f"{files.config_path.name}: seed set to {config.seed}")
    if files.end_s is None:
        notes.append(f"{files.config_path.name}: no end time; recording ends at {end_s} s (begin + warmup + duration)")
    notes.append(f"{files.config_path.name}: {' '.join(RECORDING_OPTIONS)} (collisions are counted, not teleported)")
    return notes


def record_scenario(
    path: str | Path, config: SimConfig, out_dir: Path, show_progress: bool = True, overwrite: bool = False
) -> dict[str, Any]:
    """Record a ``.sumocfg`` scenario into ``out_dir`` (logs under ``logs/``, ``manifest.json``).

    The configuration and its network are checked before ``out_dir`` is touched; a folder that
    already holds a dataset is refused unless ``overwrite``.

    The scenario is one scene whose ego logs are split one by one with ``config.split`` (in
    file order; its egos see some of the same pedestrians, see ``docs/data.md``); egos are the
    first passenger cars with long enough routes departing from ``begin + warmup_s`` on, as in
    generated scenes. A failure removes the logs this run wrote.

    Returns:
        The manifest.
    """
    files = read_sumocfg(path)
    begin_s = files.begin_s + config.warmup_s
    end_s = files.end_s if files.end_s is not None else begin_s + config.duration_s
    if end_s <= begin_s:
        raise GraphsimInputError(
            f"{files.config_path}: end time {end_s} s leaves nothing to record after begin + warmup ({begin_s} s)"
        )
    overrides = overrides_of(files, config, end_s)
    net = read_net(files.net)
    lane_map, geometry = export_lane_map_counted(net)
    log_dir = out_dir / LOG_SUBDIR
    prepare_output_dir(out_dir, log_dir, overwrite)
    spec = RunSpec(
        sumo_args=("-c", str(files.config_path.resolve())),
        begin_s=begin_s,
        end_s=end_s,
        max_egos=config.egos_per_scene,
        ego_min_route_m=config.ego_min_route_m,
        ego_min_frames=config.ego_min_frames,
        seed=config.seed,
        log_dir=log_dir,
        log_prefix="scenario",
        perception=config.perception,
        labels=config.labels,
        ego_min_crossings=config.ego_min_crossings,
    )
    with (
        removing_new_logs_on_failure(log_dir),
        tqdm(total=steps_of(end_s - files.begin_s), unit="step", disable=not show_progress, desc="graphsim sim") as bar,
    ):
        result = run_scenario(spec, net, lane_map, progress=bar.update)
    record = SceneRecord(
        scene=0, split=None, seed=config.seed, sumo_seed=config.seed, result=result, log_subdir=LOG_SUBDIR,
        map_geometry=geometry.as_dict(),
    )  # fmt: skip
    manifest = build_manifest([record], config, ProtocolConfig(), overrides, log_split=config.split)
    manifest["scenario"] = files.config_path.name
    write_manifest(out_dir, manifest)
    return manifest
