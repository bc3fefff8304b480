"""Settings of the training data: :class:`DataConfig` (protocol, split, scale fit, cache-relevant
options) and its enums :class:`Split` and :class:`ScaleStatistic`."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.protocol import ProtocolConfig


class Split(enum.Enum):
    """Which part of the data a pedestrian belongs to."""

    TRAIN = "train"
    VAL = "val"
    TEST = "test"


class ScaleStatistic(enum.Enum):
    """Which statistic of the training windows' raw speed / length / width sets the feature scales."""

    MAX = "max"  # the maximum (Section III-D, literal): one track jump (a tracker glitch) sets the speed scale
    P99 = "p99"  # the 99th percentile of the non-zero values: robust to a few glitches


@dataclass(frozen=True)
class DataConfig:
    """How windows are sampled and split.

    Attributes:
        protocol: The window protocol (T, time to event, overlap).
        train_fraction: Share of pedestrians in the training split when there is no manifest.
        split_seed: Seed of the stratified pedestrian split.
        use_manifest: Use ``manifest.json``'s per-log split when present.
        test_family: Leave-one-family-out: re-split a generated benchmark's manifest so this
            layout family is the whole test split (``""``: the manifest's own split).
        fit_scales: Fit :class:`FeatureScales` on the training windows (else keep the config's).
        scale_statistic: The statistic fitted (:class:`ScaleStatistic`).
        world_rotation_deg: Rotate every log's world (tracks, ego, lane map) about the map origin
            by this angle before sampling (evaluation of orientation dependence; 0 = as recorded).
        max_frame_gap: A window whose consecutive frames are more than this many nominal frame
            periods apart is skipped (and counted): speeds assume the nominal grid.
    """

    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    train_fraction: float = 0.7
    split_seed: int = 0
    use_manifest: bool = True
    test_family: str = ""
    fit_scales: bool = True
    scale_statistic: ScaleStatistic = ScaleStatistic.MAX
    max_frame_gap: float = 1.5
    world_rotation_deg: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 < self.train_fraction < 1.0:
            raise GraphsimInputError(f"train_fraction must lie in (0, 1), got {self.train_fraction}")
        if self.max_frame_gap < 1.0:
            raise GraphsimInputError(f"max_frame_gap must be >= 1, got {self.max_frame_gap}")
