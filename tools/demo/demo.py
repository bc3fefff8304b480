"""``graphsim demo``: simulate (or take the bundled) short scene and annotate it with the shipped model.

With the ``sim`` extra (SUMO) installed the scene is simulated fresh: one generated street
network, one ego vehicle, ``duration_s`` of recorded traffic. Without it the bundled log
``graphsim/runtime/data/demo.mcap`` (made once by the same simulation, seed 0) is used, so the
demo runs on the base install. The annotated output carries the Foxglove scene channel.
"""

from __future__ import annotations

import importlib.resources
import importlib.util
import shutil
from dataclasses import dataclass
from pathlib import Path

from graphsim.runtime.apps.annotate_options import AnnotateOptions, AnnotateSummary
from graphsim.runtime.apps.annotate_pool import annotate_many
from graphsim.runtime.common.errors import GraphsimInputError, MissingExtraError
from graphsim.runtime.inference.predictor import Predictor

DEMO_LOG_RESOURCE = ("data", "demo.mcap")
ANNOTATED_NAME = "demo_annotated.mcap"


def bundled_demo_log() -> Path:
    """Path of the bundled demo log inside the installed package."""
    return Path(str(importlib.resources.files("graphsim.runtime").joinpath(*DEMO_LOG_RESOURCE)))


def sim_unavailable_reason() -> str | None:
    """Why the ``sim`` extra cannot run here (``None`` when libsumo imports).

    libsumo links the system's X11 / GL client libraries, so an installed wheel may still fail
    to import on a bare machine; that is reported rather than crashing the demo.
    """
    if importlib.util.find_spec("libsumo") is None:
        return "the 'sim' extra is not installed (pip install 'graphsim[sim]')"
    try:
        import libsumo  # noqa: F401
    except (ImportError, OSError) as exc:
        return f"libsumo does not load ({exc}); install libx11-6 libxext6 libxrender1 libgl1"
    return None


def simulate_demo_log(out_dir: Path, seed: int = 0, duration_s: float = 20.0, show_progress: bool = True) -> Path:
    """Simulate one short scene with one ego vehicle; returns its log.

    Raises:
        MissingExtraError: SUMO is not installed.
        GraphsimInputError: The simulation produced no log (e.g. the ego left too soon).
    """
    unavailable = sim_unavailable_reason()
    if unavailable:
        raise MissingExtraError(f"cannot simulate the demo: {unavailable}")
    from graphsim.tools.sim.config import NetworkConfig, SimConfig
    from graphsim.tools.sim.dataset import generate_benchmark

    config = SimConfig(
        scenes=1,
        seed=seed,
        duration_s=duration_s,
        warmup_s=10.0,
        egos_per_scene=1,
        ego_min_frames=20,
        ego_min_route_m=50.0,
        # A small 3 × 3 grid keeps the scene compact and the simulation a few seconds long.
        network=NetworkConfig(grid_columns=(3, 3), grid_rows=(3, 3), block_length_m=(70.0, 90.0)),
    )
    generate_benchmark(config, out_dir, show_progress=show_progress)
    logs = sorted((out_dir / "logs").glob("*.mcap"))
    if not logs:
        raise GraphsimInputError(f"{out_dir}: the demo simulation wrote no log (seed {seed}); try another --seed")
    return logs[0]


@dataclass(frozen=True)
class DemoResult:
    """What the demo did.

    Attributes:
        source: ``"simulated"`` or ``"bundled"``.
        note: With the source left automatic, why simulating was not possible (else ``None``).
        input_log: The log that was annotated.
        output_log: The annotated log (opens in Foxglove).
        summary: The annotation summary.
    """

    source: str
    note: str | None
    input_log: Path
    output_log: Path
    summary: AnnotateSummary


def run_demo(
    out_dir: Path,
    model_path: str | None = None,
    use_sim: bool | None = None,
    seed: int = 0,
    duration_s: float = 20.0,
    show_progress: bool = True,
) -> DemoResult:
    """Get a scene (simulated, or the bundled log) and annotate it with Foxglove drawings.

    Args:
        out_dir: Where the scene and the annotated log go.
        model_path: ONNX model (``None``: the shipped default).
        use_sim: Simulate (``True``), use the bundled log (``False``), or simulate when SUMO is
            installed (``None``).
        seed: Simulation seed.
        duration_s: Simulated seconds.
        show_progress: Progress bars.

    Raises:
        GraphsimInputError: No model, no bundled log, or the annotation failed.
        MissingExtraError: ``use_sim=True`` where SUMO cannot run.
    """
    Predictor(model_path)  # a missing or incompatible model fails before any simulation
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    unavailable = sim_unavailable_reason() if use_sim is not False else None
    if use_sim and unavailable:
        raise MissingExtraError(f"cannot simulate the demo: {unavailable}")
    note = None
    if use_sim is None and unavailable:
        note = f"using the bundled log: {unavailable}"
    if use_sim is not False and not unavailable:
        sim_dir = out_dir / "sim"
        shutil.rmtree(sim_dir, ignore_errors=True)  # a rerun replaces the previous scene
        log = simulate_demo_log(sim_dir, seed=seed, duration_s=duration_s, show_progress=show_progress)
        source = "simulated"
    else:
        log = bundled_demo_log()
        if not log.is_file():
            raise GraphsimInputError(f"the bundled demo log '{log}' is missing from this installation")
        source = "bundled"
    output = out_dir / ANNOTATED_NAME
    options = AnnotateOptions(model_path=model_path, foxglove=True)
    summary, failures = annotate_many([log], output, options, workers=1, show_progress=show_progress)
    if failures:
        raise GraphsimInputError("; ".join(f.error for f in failures))
    return DemoResult(source=source, note=note, input_log=log, output_log=output, summary=summary)
