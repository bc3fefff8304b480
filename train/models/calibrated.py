"""A trained network with its post-hoc logit calibration, as one module.

``graphsim.train.fit.checkpoint.load_checkpoint`` wraps a run's network in :class:`CalibratedModel`
when the run was calibrated (``graphsim.train.fit.calibration``), so everything that loads a run —
``graphsim eval RUN``, the export and its self check, the benchmarks — sees the calibrated
probabilities, and the export folds the map into the ONNX graph (a Mul and an Add before the
sigmoid).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.train.models.graphsim import LogitModel


class CalibratedModel(LogitModel):
    """``forward = sigmoid(scale · network.logits + bias)``.

    A :class:`~graphsim.train.models.graphsim.LogitModel`, not a ``CrossingModel``: it has no
    normalisers of its own (its state dict is the network's under ``network.``).

    Args:
        network: A model of ``build_model`` (anything with ``logits(...)``); not copied.
        scale: Multiplies the logit (finite, > 0).
        bias: Added to the scaled logit (finite).
        description: What the calibration is (JSON-ready; exported as ONNX metadata).
    """

    def __init__(self, network: nn.Module, scale: float, bias: float, description: dict[str, Any]) -> None:
        super().__init__()
        if not (math.isfinite(scale) and math.isfinite(bias)) or scale <= 0:
            raise GraphsimInputError(f"calibration needs a finite scale > 0 and a finite bias, got {scale}, {bias}")
        self.network = network
        self.scale, self.bias = float(scale), float(bias)
        self.description = dict(description)

    @property
    def config(self) -> Any:
        """The network's architecture config."""
        return self.network.config

    def logits(self, *inputs: torch.Tensor) -> torch.Tensor:
        """(P,) calibrated logits; inputs as in ``LogitModel.forward``."""
        return self.network.logits(*inputs) * self.scale + self.bias


def uncalibrated(model: nn.Module) -> nn.Module:
    """The network inside a :class:`CalibratedModel` (its raw logits), or ``model`` itself."""
    return model.network if isinstance(model, CalibratedModel) else model
