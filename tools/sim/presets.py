"""Named simulator configurations (``graphsim sim --preset NAME``)."""

from __future__ import annotations

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.tools.sim.config import NetworkConfig, SimConfig
from graphsim.tools.sim.families import LayoutFamily

PRESETS: dict[str, SimConfig] = {
    # the default benchmark: every layout family, two scenes each
    "diverse": SimConfig(),
    # the original benchmark: 8 axis-aligned grid scenes
    "grid": SimConfig(scenes=8, network=NetworkConfig(families=(LayoutFamily.GRID.value,))),
}


def preset(name: str) -> SimConfig:
    """The preset called ``name``.

    Raises:
        GraphsimInputError: No such preset (the message lists them).
    """
    if name not in PRESETS:
        raise GraphsimInputError(f"unknown sim preset '{name}' (known: {', '.join(sorted(PRESETS))})")
    return PRESETS[name]
