"""Write the bundled demo log (``graphsim/runtime/data/demo.mcap``) that ``graphsim demo`` uses without SUMO.

It is exactly the scene ``graphsim demo`` simulates when the ``sim`` extra is present
(:func:`graphsim.tools.demo.demo.simulate_demo_log`: one small grid, one ego, 20 s), with its
default seed, so the bundled and the simulated demo agree. Deterministic; regenerate with::

    python -m graphsim.tools.sim.demo_scene runtime/data/demo.mcap
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

from graphsim.tools.demo.demo import simulate_demo_log


def write_demo_log(path: Path, seed: int = 0) -> Path:
    """Simulate the demo scene and copy its single ego log to ``path``; returns ``path``."""
    with tempfile.TemporaryDirectory(prefix="graphsim-demo-") as tmp:
        log = simulate_demo_log(Path(tmp) / "sim", seed=seed, show_progress=False)
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(log, path)
    return path


def main() -> None:
    """``python -m graphsim.tools.sim.demo_scene OUT.mcap [--seed S]``."""
    parser = argparse.ArgumentParser(description="write graphsim's bundled demo log")
    parser.add_argument("out", type=Path)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    out = write_demo_log(args.out, args.seed)
    print(f"{out}: {out.stat().st_size} bytes")


if __name__ == "__main__":
    main()
