"""The window-selection flags shared by ``graphsim train`` and ``graphsim eval``: the manifest's
split or not, the leave-one-family-out test family, the window cache and progress bars."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_window_arguments(parser: argparse.ArgumentParser) -> None:
    """``--ignore-manifest``, ``--test-family``, ``--cache-dir``, ``--no-cache``, ``--no-progress``."""
    parser.add_argument(
        "--ignore-manifest", action="store_true", help="split 70/30 by pedestrian even when manifest.json exists"
    )
    parser.add_argument(
        "--test-family",
        default=None,
        help="leave-one-family-out: this layout family of a `graphsim sim` benchmark is the test split",
    )
    parser.add_argument("--cache-dir", type=Path, default=None, help="prepared-window cache (default ~/.cache)")
    parser.add_argument("--no-cache", action="store_true", help="do not read or write the window cache")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")
