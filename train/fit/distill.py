"""Distillation targets (beyond the paper): the mean of trained teachers' logits per training window.

A seed ensemble of the same network ranks held-out layouts better than its members (the
leave-one-family-out folds, ``docs/results.md``), but costs its size in inference. A student trained on
the labels mixed with the teachers' probabilities, ``(1 - w) · y + w · σ(mean teacher logit)``, keeps the
one network's cost. The teachers' raw logits (before their post-hoc calibration) are averaged: they were
trained with the same class-weighted loss as the student, so the student learns the same logit scale
and is calibrated afterwards like any run.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError, require_extra
from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.train.data.windows import WindowSet

require_extra("torch", "train")
from graphsim.train.fit.calibration import sigmoid  # noqa: E402
from graphsim.train.fit.checkpoint import load_checkpoint  # noqa: E402
from graphsim.train.fit.trainer import predict_logits  # noqa: E402
from graphsim.train.models.calibrated import uncalibrated  # noqa: E402


def teacher_probabilities(
    teachers: tuple[str, ...], windows: WindowSet, preprocess: PreprocessConfig, batch_size: int = 256
) -> np.ndarray:
    """(W,) σ(mean over ``teachers`` of each run's uncalibrated logit) for every window of ``windows``.

    Args:
        teachers: Run folders (or checkpoint files) of torch models.
        windows: The windows, prepared with ``preprocess``.
        preprocess: The student's preprocessing (fitted feature scales included).

    Raises:
        GraphsimInputError: No teacher, or a teacher prepared its inputs otherwise than the student
            (another frame, layout or fitted scale), naming the run.
    """
    if not teachers:
        raise GraphsimInputError("distillation needs at least one teacher run")
    total = np.zeros(len(windows), dtype=np.float64)
    for run in teachers:
        model, metadata = load_checkpoint(run)
        if metadata.preprocess.to_stable_dict() != preprocess.to_stable_dict():
            raise GraphsimInputError(
                f"{Path(run)}: teacher preprocessing differs from the student's (its fitted scales, frame "
                "or layout): train the teachers on the same data and preprocessing"
            )
        total += predict_logits(uncalibrated(model), windows, batch_size)
    return sigmoid(total / len(teachers)).astype(np.float32)
