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

import copy

import torch
from torch import nn

from graphsim.train.model_config import GraphNorm
from graphsim.train.normalization import ChannelShift, MaskedBatchNorm, NodeLayerNorm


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


def _scale_conv(conv: nn.Conv2d, scale: torch.Tensor, shift: torch.Tensor | None) -> None:
    """In place: conv(x) · scale (+ shift) per output channel, as the conv's own weight and bias."""
    conv.weight.mul_(scale[:, None, None, None])
    conv.bias.mul_(scale)
    if shift is not None:
        conv.bias.add_(shift)


@torch.no_grad()
def fold_block_norms(block: StGcnBlock) -> StGcnBlock:
    """An eval-mode copy of ``block`` with its BatchNorms folded into the convolutions before them.

    Eval-mode BN is y = x · s + t per channel. After the temporal and the residual convolution
    both s and t fold into that convolution. After the graph convolution only s does:
    A (X W s + b s) = s · A (X W + b), but the shift is not multiplied by A's row sums, so it
    stays as a :class:`ChannelShift`. The same function as ``block.eval()`` up to float rounding;
    blocks with :class:`NodeLayerNorm` (data-dependent) are returned unchanged (copied).

    Args:
        block: A trained block.

    Returns:
        A new block in eval mode; ``block`` is not modified.
    """
    folded = copy.deepcopy(block).eval()
    if not isinstance(folded.norm1, MaskedBatchNorm):
        return folded
    scale, shift = folded.norm1.eval_affine()
    _scale_conv(folded.spatial, scale, None)
    folded.norm1 = ChannelShift(shift)
    _scale_conv(folded.temporal, *folded.norm2.eval_affine())
    folded.norm2 = ChannelShift()
    if folded.residual_conv is not None:
        _scale_conv(folded.residual_conv, *folded.residual_norm.eval_affine())
        folded.residual_norm = ChannelShift()
    return folded


class TargetBlockGemm(nn.Module):
    """A folded ``target_only`` block (:func:`fold_block_norms`) computed as matrix products.

    Inference only. Node 0's activations are held as (B, T, C) so every convolution is one GEMM:
    the 1×1 convolutions multiply by Wᵀ, and the temporal convolution becomes a product with
    the K shifted copies of the zero-padded sequence side by side (K·C inputs), which
    onnxruntime runs about twice as fast as its Conv on a (B, C, T, 1) tensor. The same function
    as the block up to float rounding.

    Args:
        block: A block from :func:`fold_block_norms` built with ``target_only`` and MaskedBatchNorm.
    """

    def __init__(self, block: StGcnBlock) -> None:
        super().__init__()
        if not (block.target_only and isinstance(block.norm1, ChannelShift)):
            raise ValueError("TargetBlockGemm needs a folded target_only block")
        kernel = block.temporal.kernel_size[0]
        self.pad = block.temporal.padding[0]
        self.kernel = kernel
        with torch.no_grad():
            self.register_buffer("spatial_weight", block.spatial.weight[:, :, 0, 0].t().contiguous())  # (C_in, C_out)
            self.register_buffer("spatial_bias", block.spatial.bias.clone())
            self.register_buffer("shift1", block.norm1.shift.clone())
            # (C_out, C_out, K, 1) -> (K·C_out, C_out), row k·C + c is tap k of input channel c.
            temporal = block.temporal.weight[..., 0].permute(2, 1, 0).reshape(kernel * block.temporal.in_channels, -1)
            self.register_buffer("temporal_weight", temporal.contiguous())
            self.register_buffer("temporal_bias", block.temporal.bias.clone())
            if block.residual_conv is None:
                self.residual_weight = self.residual_bias = None
            else:
                self.register_buffer("residual_weight", block.residual_conv.weight[:, :, 0, 0].t().contiguous())
                self.register_buffer("residual_bias", block.residual_conv.bias.clone())
        self.act1 = copy.deepcopy(block.act1)
        self.act_out = copy.deepcopy(block.act_out)

    def forward(self, x: torch.Tensor, adjacency: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        """As :meth:`StGcnBlock.forward` with ``target_only``: (B, C_in, T, N) -> (B, C_out, T, 1)."""
        row0 = adjacency[:, :, 0, :] * node_mask[:, None, :]  # (B, T, N)
        frames = x.shape[2]
        z = torch.einsum("btj,bctj->btc", row0, x)  # (A X) for node 0, (B, T, C_in)
        h = z @ self.spatial_weight + self.spatial_bias * row0.sum(dim=-1, keepdim=True) + self.shift1
        h = nn.functional.pad(self.act1(h), (0, 0, self.pad, self.pad))  # (B, T + 2·pad, C_out)
        taps = torch.cat([h[:, k : k + frames] for k in range(self.kernel)], dim=-1)
        h = taps @ self.temporal_weight + self.temporal_bias
        res = x[..., 0].transpose(1, 2)  # (B, T, C_in)
        if self.residual_weight is not None:
            res = res @ self.residual_weight + self.residual_bias
        out = self.act_out(h + res) * node_mask[:, :1, None]
        return out.transpose(1, 2)[..., None]


class GraphBlockGemm(nn.Module):
    """A folded all-node block (:func:`fold_block_norms`, not ``target_only``) for inference.

    The same function as the block up to float rounding, cheaper on large graphs: padded nodes
    are masked in the (B, C, T, N) activations rather than in the (B, T, N, N) adjacency
    (A diag(m) X = A (m ⊙ X); C < N for the 35 node features and 100 objects), and the
    aggregation is a batched MatMul over (B, T, N, C) instead of an Einsum, which onnxruntime
    runs several times slower.

    Args:
        block: A block from :func:`fold_block_norms` built without ``target_only``.
    """

    def __init__(self, block: StGcnBlock) -> None:
        super().__init__()
        if block.target_only:
            raise ValueError("GraphBlockGemm needs an all-node block; use TargetBlockGemm for target_only")
        self.block = block

    def forward(self, x: torch.Tensor, adjacency: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        """As :meth:`StGcnBlock.forward`: (B, C_in, T, N) -> (B, C_out, T, N)."""
        b = self.block
        mask = node_mask[:, None, None, :]
        if b.aggregate_first:
            agg = (adjacency @ (x * mask).permute(0, 2, 3, 1)).permute(0, 3, 1, 2)  # (A_m X), (B, C_in, T, N)
            row_sums = (adjacency @ node_mask[:, None, :, None])[..., 0]  # (A_m 1), (B, T, N)
            h = nn.functional.conv2d(agg, b.spatial.weight) + b.spatial.bias[None, :, None, None] * row_sums[:, None]
        else:
            h = (adjacency @ (b.spatial(x) * mask).permute(0, 2, 3, 1)).permute(0, 3, 1, 2)
        h = b.act1(b.norm1(h, node_mask))
        h = b.norm2(b.temporal(h), node_mask)
        res = x if b.residual_conv is None else b.residual_norm(b.residual_conv(x), node_mask)
        return b.act_out(h + res) * mask
