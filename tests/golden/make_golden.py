"""Golden preprocessing outputs: ``python -m tests.golden.make_golden`` rewrites ``preprocess.npz``.

The cases are windows of the shipped demo log (a simulated scene on its own lane map) and of a
synthetic dense scene, each prepared under the default config and under one config per
non-default value of every enum option. ``test_golden.py`` re-prepares them and compares. Rerun
this script only when a change is meant to change preprocessing output (and bump
``PREPROCESS_VERSION``); say why in the commit.
"""

from __future__ import annotations

import dataclasses
import enum
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.mcap_log import TOPIC_MAP, TOPIC_TRACKS, iter_log
from graphsim.runtime.preprocessing.config import DynamicsFrame, PreprocessConfig
from graphsim.runtime.preprocessing.preprocessor import Preprocessor
from graphsim.runtime.preprocessing.tracks import Category, frame_from_proto, window_from_frames
from graphsim.runtime.proto import pb
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene

GOLDEN = Path(__file__).with_name("preprocess.npz")
DEMO_LOG = Path(__file__).resolve().parents[2] / "runtime" / "data" / "demo.mcap"
DEMO_WINDOW_STARTS = (60, 150)  # frames of the demo log where windows start
SYNTHETIC = (6, 30, 2)  # pedestrians, objects, windows
MAX_TARGETS = 3  # the first targets by track id: enough to cover padding, small enough to store


def configs() -> Iterator[tuple[str, PreprocessConfig]]:
    """The default config, then one per non-default value of every enum field."""
    base = PreprocessConfig()
    yield "default", base
    for f in dataclasses.fields(base):
        value = getattr(base, f.name)
        if isinstance(value, enum.Enum):
            for other in type(value):
                if other is not value:
                    yield f"{f.name}={other.value}", _valid(base, f.name, other)


def _valid(base: PreprocessConfig, name: str, value: enum.Enum) -> PreprocessConfig:
    """``base`` with ``name = value``, and target-relative dynamics where the value requires them."""
    try:
        return dataclasses.replace(base, **{name: value})
    except GraphsimInputError:
        return dataclasses.replace(base, **{name: value, "dynamics_frame": DynamicsFrame.TARGET_RELATIVE})


def cases() -> Iterator[tuple[str, pb.LaneMap, list]]:
    """(name, lane map, window) of every golden window."""
    lane_map, frames = None, []
    for record in iter_log(DEMO_LOG, [TOPIC_MAP, TOPIC_TRACKS]):
        if record.topic == TOPIC_MAP and lane_map is None:
            lane_map = record.message
        elif record.topic == TOPIC_TRACKS:
            frames.append(frame_from_proto(record.message))
    assert lane_map is not None, f"{DEMO_LOG}: no lane map"
    t = PreprocessConfig().window_frames
    for start in DEMO_WINDOW_STARTS:
        yield f"demo@{start}", lane_map, window_from_frames(frames[start : start + t])
    peds, objects, windows = SYNTHETIC
    synthetic = [frame_from_proto(m) for m in synthetic_scene(peds, objects, t + windows - 1, seed=7)]
    for start in range(windows):
        yield f"synthetic@{start}", grid_lane_map(), window_from_frames(synthetic[start : start + t])


def targets(window) -> list[str]:
    """The first :data:`MAX_TARGETS` pedestrians of a window by track id."""
    ids = [tid for tid, c in zip(window.track_ids, window.category, strict=True) if c == Category.PEDESTRIAN]
    return sorted(ids)[:MAX_TARGETS]


def prepare_all() -> dict[str, np.ndarray]:
    """Every golden array, keyed ``<case>|<config>|<field>``."""
    out: dict[str, np.ndarray] = {}
    case_list = list(cases())
    for config_name, config in configs():
        preprocessors: dict[int, Preprocessor] = {}
        for case_name, lane_map, window in case_list:
            pre = preprocessors.setdefault(id(lane_map), Preprocessor(lane_map, config))
            inputs = pre.prepare(window, targets(window))
            key = f"{case_name}|{config_name}"
            out[f"{key}|targets"] = np.array(inputs.target_track_ids, dtype=str)
            out[f"{key}|node_columns"] = inputs.node_columns
            for name, arr in inputs.feeds().items():
                out[f"{key}|{name}"] = arr
    return out


def main() -> int:
    """Write ``preprocess.npz``."""
    arrays = prepare_all()
    np.savez_compressed(GOLDEN, **arrays)
    print(f"{GOLDEN}: {len(arrays)} arrays, {GOLDEN.stat().st_size / 1e3:.0f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
