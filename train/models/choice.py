"""What ``graphsim train`` / ``graphsim prepare`` ``--model`` name: a network kind or the logistic
floor, and the preprocessing each trains on. Torch-free, so the CLIs can declare their choices
without importing a network.
"""

from __future__ import annotations

import argparse
import enum

from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.train.models.config import ModelKind


class ModelChoice(enum.Enum):
    """What ``graphsim train --model`` trains."""

    GRAPHSIM = "graphsim"
    SOCIAL_STGCNN = "social_stgcnn"
    SF_GRU = "sf_gru"
    LOGREG = "logreg"

    @property
    def kind(self) -> ModelKind | None:
        """The torch model kind (None for the logistic regression)."""
        return None if self is ModelChoice.LOGREG else ModelKind(self.value)


def preprocess_for(choice: ModelChoice, base: PreprocessConfig) -> PreprocessConfig:
    """The preprocessing a model choice trains on: Social-STGCNN swaps in its own node features and edges."""
    if choice is ModelChoice.SOCIAL_STGCNN:
        from graphsim.train.models.baselines import baseline_preprocess

        return baseline_preprocess(base)
    return base


def add_model_argument(parser: argparse.ArgumentParser, help_text: str) -> None:
    """``--model`` (one :class:`ModelChoice` value, default ``graphsim``) on ``parser``."""
    choices = [c.value for c in ModelChoice]
    default = ModelChoice.GRAPHSIM.value
    parser.add_argument("--model", default=default, choices=choices, help=f"{help_text} (default {default})")
