"""The road-layout families of the generated benchmark (names only; ``layouts`` draws them)."""

from __future__ import annotations

import enum


class LayoutFamily(enum.Enum):
    """A road-layout family; the value is its name in configs, the manifest and ``--test-family``."""

    GRID = "grid"  # axis-aligned rectangular grid (the original benchmark)
    ROTATED_GRID = "rotated_grid"  # the same grids at an arbitrary heading
    IRREGULAR_GRID = "irregular_grid"  # sheared, jittered junctions, curved streets, at a heading
    SPIDER = "spider"  # netgenerate's spider: radial arms and rings
    RANDOM = "random"  # netgenerate's random networks
    ARTERIAL = "arterial"  # a multi-lane signalised arterial crossing local streets, T-junctions, dead ends
    ROUNDABOUT = "roundabout"  # a roundabout whose arms meet a ring of local streets


# the default benchmark's families, drawn round-robin by scene index
DEFAULT_FAMILIES: tuple[str, ...] = tuple(f.value for f in LayoutFamily)
FAMILY_NAMES = frozenset(DEFAULT_FAMILIES)
