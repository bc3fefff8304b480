"""Spatio-temporal graph convolution: the st-gcn block of Social-STGCNN with Z = A V W.

The block (Mohamed et al. 2020, their ``st_gcn``): a 1×1 convolution to the output channels
(W), aggregation with each frame's adjacency (A ·), then BN → PReLU → temporal convolution
(kernel 3 over frames, padding 1) → BN → dropout, plus a residual (identity, or 1×1 conv + BN
when the width changes) and a final PReLU. Tensors are (batch, channels, T, nodes).

Aggregation follows Z = A V W (Kipf & Welling): output node i sums A[i, j] V_j over nodes j,
on the adjacency as preprocessing normalised it (``PreprocessConfig.adjacency_norm``).

Graph-SIM only uses the target's (node 0's) output, so a block built with
``target_only=True`` aggregates with row 0 of A alone (``A[:, :, 0, :] @ H``) and returns a
single node: the second layer costs O(N) instead of O(N²) (NOTES item 12).

Padding: adjacency columns of padded nodes are zeroed and padded outputs are set to 0, and the
normalisation skips padded nodes, so padded nodes change nothing real.
"""

from __future__ import annotations

import torch
from torch import nn

from graphsim.train.model_config import GraphNorm
from graphsim.train.normalization import MaskedBatchNorm, NodeLayerNorm


def graph_aggregate(x: torch.Tensor, adjacency: torch.Tensor) -> torch.Tensor:
    """Z[b, c, t, i] = Σ_j A[b, t, i, j] · X[b, c, t, j].

    Args:
        x: (B, C, T, N_in) node activations.
        adjacency: (B, T, N_out, N_in) adjacency rows to aggregate with.

    Returns:
        (B, C, T, N_out).
    """
    return torch.einsum("btij,bctj->bcti", adjacency, x)


def graph_conv(x: torch.Tensor, adjacency: torch.Tensor, conv: nn.Conv2d, aggregate_first: bool) -> torch.Tensor:
    """Z = A (X W + b) with the 1×1 convolution ``conv`` as W, b.

    Both orders are the same linear map: A (X W + 1 bᵀ) = (A X) W + (A 1) bᵀ. Aggregating first
    is cheaper when the convolution widens the channels or when only a few output rows are
    needed (the target-only layer computes its 512 channels for node 0 alone). The order is a
    static choice so that exported graphs do not branch on the node count.

    Args:
        x: (B, C_in, T, N_in).
        adjacency: (B, T, N_out, N_in).
        conv: A ``Conv2d(C_in, C_out, 1)`` with bias.
        aggregate_first: Compute (A X) W + (A 1) bᵀ rather than A (X W + b).

    Returns:
        (B, C_out, T, N_out).
    """
    if not aggregate_first:
        return graph_aggregate(conv(x), adjacency)
    aggregated = nn.functional.conv2d(graph_aggregate(x, adjacency), conv.weight)
    return aggregated + conv.bias[None, :, None, None] * adjacency.sum(dim=-1)[:, None]


def _norm(kind: GraphNorm, channels: int) -> nn.Module:
    return MaskedBatchNorm(channels) if kind is GraphNorm.MASKED_BATCH else NodeLayerNorm(channels)


class StGcnBlock(nn.Module):
    """One st-gcn block.

    Args:
        in_channels: Input width C_in.
        out_channels: Output width C_out.
        temporal_kernel: Odd kernel size over frames (3).
        norm: Normalisation kind.
        dropout: Dropout probability after the temporal convolution.
        target_only: Compute node 0's output only (aggregation with row 0 of A).
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        temporal_kernel: int = 3,
        norm: GraphNorm = GraphNorm.MASKED_BATCH,
        dropout: float = 0.0,
        target_only: bool = False,
    ) -> None:
        super().__init__()
        self.target_only = target_only
        self.aggregate_first = target_only or out_channels > in_channels
        self.spatial = nn.Conv2d(in_channels, out_channels, kernel_size=1)
        self.norm1 = _norm(norm, out_channels)
        self.act1 = nn.PReLU()
        self.temporal = nn.Conv2d(
            out_channels, out_channels, kernel_size=(temporal_kernel, 1), padding=((temporal_kernel - 1) // 2, 0)
        )
        self.norm2 = _norm(norm, out_channels)
        self.dropout = nn.Dropout(dropout)
        self.residual_conv = None if in_channels == out_channels else nn.Conv2d(in_channels, out_channels, 1)
        self.residual_norm = None if in_channels == out_channels else _norm(norm, out_channels)
        self.act_out = nn.PReLU()

    def forward(self, x: torch.Tensor, adjacency: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        """Apply the block.

        Args:
            x: (B, C_in, T, N) activations; padded nodes may hold anything.
            adjacency: (B, T, N, N) adjacency per frame.
            node_mask: (B, N), 1 for real nodes, 0 for padding.

        Returns:
            (B, C_out, T, N), or (B, C_out, T, 1) with ``target_only``; padded nodes are 0.
        """
        # Padded nodes may carry non-zero activations (biases); masking the adjacency columns keeps
        # them out of every real node's sum whatever preprocessing put there.
        adjacency = adjacency * node_mask[:, None, None, :]
        if self.target_only:
            adjacency = adjacency[:, :, :1, :]
            x_out_nodes = x[..., :1]
            out_mask = node_mask[:, :1]
        else:
            x_out_nodes = x
            out_mask = node_mask
        h = graph_conv(x, adjacency, self.spatial, self.aggregate_first)
        h = self.act1(self.norm1(h, out_mask))
        h = self.dropout(self.norm2(self.temporal(h), out_mask))
        if self.residual_conv is None:
            res = x_out_nodes
        else:
            res = self.residual_norm(self.residual_conv(x_out_nodes), out_mask)
        return self.act_out(h + res) * out_mask[:, None, None, :]
