"""Normalisation layers that respect node padding, and the dynamics input normaliser.

Padded nodes (``node_mask == 0``) must not change any real output. Graph convolutions already
ignore them (their adjacency columns are masked), but a plain ``BatchNorm2d`` would average
their activations into the batch statistics in training mode. :class:`MaskedBatchNorm` computes
the statistics over real nodes only; :class:`NodeLayerNorm` normalises each node on its own and
so never sees the batch at all.
"""

from __future__ import annotations

import torch
from torch import nn


class MaskedBatchNorm(nn.Module):
    """``BatchNorm2d`` over (batch, channels, T, nodes) whose statistics skip padded nodes.

    Training mode normalises with the mean / biased variance of the real positions and
    updates running statistics (unbiased variance, momentum as in ``BatchNorm2d``); eval mode
    uses the running statistics, which exports to ONNX as a plain affine map.
    """

    def __init__(self, channels: int, momentum: float = 0.1, eps: float = 1e-5) -> None:
        super().__init__()
        self.momentum = momentum
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))
        self.register_buffer("running_mean", torch.zeros(channels))
        self.register_buffer("running_var", torch.ones(channels))

    def forward(self, x: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        """:meth:`forward_nodes_last` on (B, C, T, N) activations (channels on axis 1)."""
        return self.forward_nodes_last(x.permute(0, 2, 3, 1), node_mask).permute(0, 3, 1, 2)

    def forward_nodes_last(self, x: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        """Normalise ``x`` (statistics per last-axis channel).

        Args:
            x: (B, T, N, C) activations.
            node_mask: (B, N), 1 for real nodes.

        Returns:
            (B, T, N, C); padded positions carry unspecified (finite) values.
        """
        if self.training:
            weights = node_mask[:, None, :, None]  # (B, 1, N, 1), broadcast over frames and channels
            count = weights.sum() * x.shape[1]
            mean = (x * weights).sum(dim=(0, 1, 2)) / count
            var = (((x - mean) ** 2) * weights).sum(dim=(0, 1, 2)) / count
            with torch.no_grad():
                unbiased = var * count / torch.clamp(count - 1, min=1.0)
                self.running_mean.lerp_(mean, self.momentum)
                self.running_var.lerp_(unbiased, self.momentum)
            scale = self.weight * torch.rsqrt(var + self.eps)
            shift = self.bias - mean * scale
        else:
            scale, shift = self.eval_affine()
        return x * scale + shift

    def eval_affine(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Eval mode's per-channel (scale, shift), each (C,): y = x · scale + shift."""
        scale = self.weight * torch.rsqrt(self.running_var + self.eps)
        return scale, self.bias - self.running_mean * scale


class ChannelShift(nn.Module):
    """What is left of an eval-mode :class:`MaskedBatchNorm` once its scale is folded into the
    convolution before it (:func:`graphsim.train.nn.gcn.fold_block_norms`): a per-channel shift, or
    nothing when the shift went into that convolution's bias too."""

    def __init__(self, shift: torch.Tensor | None = None) -> None:
        super().__init__()
        self.register_buffer("shift", None if shift is None else shift.detach().clone())

    def forward(self, x: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        """(B, C, T, N) -> (B, C, T, N); ``node_mask`` is unused (the map is per channel)."""
        return x if self.shift is None else x + self.shift[None, :, None, None]

    def forward_nodes_last(self, x: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` on (B, T, N, C) activations."""
        return x if self.shift is None else x + self.shift


class NodeLayerNorm(nn.Module):
    """LayerNorm over channels for each (sample, frame, node) separately."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(channels)

    def forward(self, x: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        """(B, C, T, N) -> (B, C, T, N); ``node_mask`` is unused: nodes never mix here."""
        return self.norm(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)

    def forward_nodes_last(self, x: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` on (B, T, N, C) activations."""
        return self.norm(x)


class DynamicsNormalizer(nn.Module):
    """Fixed per-feature shift/scale of the (P, T, 4) dynamics vectors.

    With the paper's global coordinates (method.md item 9) x, y are ~1e3 m and velocities are
    displacements ×1000, far from unit scale; an LSTM fed these saturates. The mean and
    standard deviation are fitted once on the training windows
    (:func:`graphsim.train.models.registry.fit_input_normalization`) and stored as buffers, so they
    travel with the state dict and are baked into the ONNX graph. Until fitted they are the
    identity (mean 0, std 1).
    """

    def __init__(self, features: int = 4) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(features))
        self.register_buffer("std", torch.ones(features))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(..., F) -> (..., F) standardised."""
        return (x - self.mean) / self.std

    @torch.no_grad()
    def set_statistics(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Store fitted statistics; a (near-)constant feature keeps scale 1 instead of exploding."""
        self.mean.copy_(mean.to(self.mean.dtype))
        self.std.copy_(torch.where(std > 1e-6, std, torch.ones_like(std)).to(self.std.dtype))
