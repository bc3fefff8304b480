"""Spatio-temporal graph convolution: the st-gcn block of Social-STGCNN with Z = A V W.

The block (Mohamed et al. 2020, their ``st_gcn``): a 1×1 convolution to the output channels
(W), aggregation with each frame's adjacency (A ·), then BN → PReLU → temporal convolution
(kernel 3 over frames, padding 1) → BN → dropout, plus a residual (identity, or 1×1 conv + BN
when the width changes) and a final PReLU. The block takes and returns (batch, channels, T, nodes)
tensors as Social-STGCNN does, but computes nodes-last, (batch, T, nodes, channels), where every
convolution is a GEMM on the last axis (:meth:`StGcnBlock.forward_nodes_last`).

Aggregation follows Z = A V W (Kipf & Welling): output node i sums A[i, j] V_j over nodes j,
on the adjacency as preprocessing normalised it (``PreprocessConfig.adjacency_norm``).

Graph-SIM only uses the target's (node 0's) output, so a block built with
``target_only=True`` aggregates with row 0 of A alone (``A[:, :, 0, :] @ H``) and returns a
single node: the second layer costs O(N) instead of O(N²) (method.md item 12).

Padding: adjacency columns of padded nodes are zeroed and padded outputs are set to 0, and the
normalisation skips padded nodes, so padded nodes change nothing real.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from graphsim.train.models.config import GraphNorm
from graphsim.train.nn.normalization import ChannelShift, MaskedBatchNorm, NodeLayerNorm


def graph_aggregate(x: torch.Tensor, adjacency: torch.Tensor) -> torch.Tensor:
    """Z[b, t, i, c] = Σ_j A[b, t, i, j] · X[b, t, j, c], one batched MatMul.

    Args:
        x: (B, T, N_in, C) node activations, nodes before channels.
        adjacency: (B, T, N_out, N_in) adjacency rows to aggregate with.

    Returns:
        (B, T, N_out, C).
    """
    return adjacency @ x


def graph_conv(x: torch.Tensor, adjacency: torch.Tensor, conv: nn.Conv2d, aggregate_first: bool) -> torch.Tensor:
    """Z = A (X W + b) with the 1×1 convolution ``conv`` as W, b, on nodes-last activations.

    Both orders are the same linear map: A (X W + 1 bᵀ) = (A X) W + (A 1) bᵀ. Aggregating first
    is cheaper when the convolution widens the channels or when only a few output rows are
    needed (the target-only layer computes its 512 channels for node 0 alone). The order is a
    static choice so that exported graphs do not branch on the node count.

    Args:
        x: (B, T, N_in, C_in).
        adjacency: (B, T, N_out, N_in).
        conv: A ``Conv2d(C_in, C_out, 1)`` with bias, applied as a Linear on the last axis.
        aggregate_first: Compute (A X) W + (A 1) bᵀ rather than A (X W + b).

    Returns:
        (B, T, N_out, C_out).
    """
    weight = conv.weight.flatten(1)  # (C_out, C_in), a view
    if not aggregate_first:
        return graph_aggregate(nn.functional.linear(x, weight, conv.bias), adjacency)
    aggregated = nn.functional.linear(graph_aggregate(x, adjacency), weight)
    return aggregated + conv.bias * adjacency.sum(dim=-1, keepdim=True)


def temporal_conv(x: torch.Tensor, conv: nn.Conv2d) -> torch.Tensor:
    """``conv`` (kernel (K, 1) over frames, zero padding) on nodes-last activations, as one GEMM.

    The K zero-padded frame shifts are stacked behind the channels so that column c·K + k
    matches ``conv.weight.flatten(1)`` (a view of the (C_out, C_in, K, 1) weight): on CPU this
    is about twice as fast as the convolution of the (B, C, T, N) layout, whose width-1
    "images" suit oneDNN badly (512 channels × 5 frames × 1 node in the target-only layer).

    Args:
        x: (B, T, N, C_in).
        conv: A ``Conv2d(C_in, C_out, (K, 1), padding=((K - 1) // 2, 0))``.

    Returns:
        (B, T, N, C_out).
    """
    kernel, pad, frames = conv.kernel_size[0], conv.padding[0], x.shape[1]
    padded = nn.functional.pad(x, (0, 0, 0, 0, pad, pad))
    taps = torch.stack([padded[:, k : k + frames] for k in range(kernel)], dim=-1)  # (B, T, N, C_in, K)
    return nn.functional.linear(taps.flatten(-2), conv.weight.flatten(1), conv.bias)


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
        # Computed nodes-last: permuting to (B, T, N, C) and back are views, and a (B, C, T, N)
        # input that is itself a permuted nodes-last tensor (the previous block's output, or
        # Graph-SIM's (B, T, N, Q) node features) costs no copy.
        return self.forward_nodes_last(x.permute(0, 2, 3, 1), adjacency, node_mask).permute(0, 3, 1, 2)

    def forward_nodes_last(self, x: torch.Tensor, adjacency: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` on (B, T, N, C) activations: the 1×1 and temporal convolutions are
        GEMMs on the last axis, the aggregation a batched MatMul (twice as fast to train on CPU
        as the (B, C, T, N) convolutions; the same function up to float rounding).

        Args:
            x: (B, T, N, C_in) activations; padded nodes may hold anything finite.
            adjacency: (B, T, N, N) adjacency per frame.
            node_mask: (B, N), 1 for real nodes, 0 for padding.

        Returns:
            (B, T, N, C_out), or (B, T, 1, C_out) with ``target_only``; padded nodes are 0.
        """
        if self.target_only:
            adjacency = adjacency[:, :, :1, :]
            x_out_nodes = x[:, :, :1]
            out_mask = node_mask[:, :1]
        else:
            x_out_nodes = x
            out_mask = node_mask
        # Padded nodes may carry non-zero activations (biases); masking the adjacency columns keeps
        # them out of every real node's sum whatever preprocessing put there (after the row slice:
        # the target-only layer masks B·T·N values, not B·T·N²).
        adjacency = adjacency * node_mask[:, None, None, :]
        h = graph_conv(x, adjacency, self.spatial, self.aggregate_first)
        h = self.act1(self.norm1.forward_nodes_last(h, out_mask))
        h = self.dropout(self.norm2.forward_nodes_last(temporal_conv(h, self.temporal), out_mask))
        if self.residual_conv is None:
            res = x_out_nodes
        else:
            conv = self.residual_conv
            res = nn.functional.linear(x_out_nodes, conv.weight.flatten(1), conv.bias)
            res = self.residual_norm.forward_nodes_last(res, out_mask)
        return self.act_out(h + res) * out_mask[:, None, :, None]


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


def _slope(act: nn.PReLU) -> float:
    """The slope of a single-parameter PReLU, which is exactly LeakyReLU(slope): onnxruntime runs
    LeakyRelu vectorised but PRelu with a broadcast slope several times slower."""
    if act.weight.numel() != 1:
        raise ValueError(f"expected a single-parameter PReLU, got {act.weight.numel()} parameters")
    return float(act.weight.detach())


class FoldedEmbedding(nn.Module):
    """Graph-SIM's two folded st-gcn blocks (:func:`fold_block_norms`: all-node, then ``target_only``,
    both with MaskedBatchNorm) as one inference module, laid out for onnxruntime's CPU kernels.

    The same function as ``block2(block1(x))`` up to float rounding, fastest of the layouts
    measured (``git show a54f9b9:docs/history/benchmarks-2026-12.md``, "Inference optimisation"):

    - Layer 1 aggregates the (B, T, N, Q) node features as they arrive: one MatMul
      A diag(m) [X, 1] gives A_m X and the row sums A_m 1 together, so the spatial bias scaled
      by the row sums is a weight row of the 1×1 convolution. Its convolutions stay Conv on
      (B, C, T, N), which onnxruntime runs in its blocked NCHWc layout at near-peak FLOP rate (a
      (B·T·N, K·C) GEMM of the same temporal convolution was 2× slower; its biases are summed
      into the temporal convolution's).
    - Layer 2 needs node 0 only. Its aggregation with row 0 of A_m and the read-out of node 0's
      residual input are one batched MatMul ([row 0 | one-hot node 0] times layer 1's output
      read nodes-last), then GEMMs on (B, T, C): the 1×1 convolutions multiply by Wᵀ, the
      temporal one takes the K shifted frames side by side (K·C2 inputs) with the residual's
      input appended (weights stacked, biases summed).
    - Single-slope PReLUs run as LeakyReLU (exactly the same map), which onnxruntime
      vectorises and fuses into Conv; onnxruntime's PRelu with a broadcast slope is several
      times slower.
    - Layer 1's output mask is dropped: layer 2 reads it only through row 0 of A_m (padded
      columns are 0) and through node 0's residual, whose output is masked by m_0.

    Args:
        block1: Folded all-node block (Q -> C1).
        block2: Folded ``target_only`` block (C1 -> C2).
    """

    def __init__(self, block1: StGcnBlock, block2: StGcnBlock) -> None:
        super().__init__()
        if block1.target_only or not block2.target_only:
            raise ValueError("FoldedEmbedding needs an all-node block then a target_only block")
        if not (isinstance(block1.norm1, ChannelShift) and isinstance(block2.norm1, ChannelShift)):
            raise ValueError("FoldedEmbedding needs blocks folded by fold_block_norms with MaskedBatchNorm")
        self.pad1 = block1.temporal.padding[0]
        self.kernel2, self.pad2 = block2.temporal.kernel_size[0], block2.temporal.padding[0]
        self.slopes = (_slope(block1.act1), _slope(block1.act_out), _slope(block2.act1), _slope(block2.act_out))
        with torch.no_grad():
            # layer 1: spatial 1x1 conv on [A_m X, A_m 1] (bias as the last input channel), norm shift as bias
            spatial1 = torch.cat([block1.spatial.weight, block1.spatial.bias[:, None, None, None]], dim=1)
            self.register_buffer("spatial1", spatial1.contiguous())
            self.register_buffer("shift1", block1.norm1.shift.clone())
            self.register_buffer("temporal1", block1.temporal.weight.clone())
            residual = block1.residual_conv
            self.register_buffer("residual1", None if residual is None else residual.weight.clone())
            bias1 = block1.temporal.bias if residual is None else block1.temporal.bias + residual.bias
            self.register_buffer("bias1", bias1.clone())
            self.register_buffer("spatial2", block2.spatial.weight[:, :, 0, 0].t().contiguous())  # (C1, C2)
            self.register_buffer("spatial2_bias", block2.spatial.bias.clone())
            self.register_buffer("shift2", block2.norm1.shift.clone())
            conv = block2.temporal
            # (C2, C2, K, 1) -> (K·C2, C2): row k·C2 + c is tap k of input channel c
            taps = conv.weight[..., 0].permute(2, 1, 0).reshape(self.kernel2 * conv.in_channels, -1)
            residual = block2.residual_conv
            if residual is None:
                self.residual2 = False
                temporal2, bias2 = taps, conv.bias
            else:
                self.residual2 = True
                temporal2 = torch.cat([taps, residual.weight[:, :, 0, 0].t()])
                bias2 = conv.bias + residual.bias
            self.register_buffer("temporal2", temporal2.contiguous())
            self.register_buffer("bias2", bias2.clone())

    def forward(self, nodes: torch.Tensor, adjacency: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        """The target embedding.

        Args:
            nodes: (B, T, N, Q) node features; padded nodes may hold anything finite.
            adjacency: (B, T, N, N).
            node_mask: (B, N), 1 real / 0 padding.

        Returns:
            (B, T, C2), node 0's output of block 2 (0 where node 0 is padding).
        """
        frames, num_nodes = nodes.shape[1], nodes.shape[2]
        slope1, slope1_out, slope2, slope2_out = self.slopes
        leaky, conv2d = nn.functional.leaky_relu, nn.functional.conv2d
        mask = node_mask[:, None, :, None].expand(-1, frames, -1, -1)  # (B, T, N, 1)
        agg = adjacency @ torch.cat([nodes * mask, mask], dim=-1)  # [A_m X, A_m 1], (B, T, N, Q + 1)
        h = leaky(conv2d(agg.permute(0, 3, 1, 2), self.spatial1, self.shift1), slope1)  # (B, C1, T, N)
        h1 = conv2d(h, self.temporal1, self.bias1, padding=(self.pad1, 0))
        x = nodes.permute(0, 3, 1, 2)
        h1 = leaky(h1 + (x if self.residual1 is None else conv2d(x, self.residual1)), slope1_out)
        # row 0 of A_m and a one-hot of node 0, against layer 1 read nodes-last: A_m H1 at node 0 and
        # H1 at node 0 in one batched MatMul (B, T, 2, N) @ (B, T, N, C1)
        row0 = adjacency[:, :, :1, :] * node_mask[:, None, None, :]  # (B, T, 1, N)
        node0 = (torch.arange(num_nodes) == 0).to(row0.dtype).expand_as(row0)
        picked = torch.cat([row0, node0], dim=2) @ h1.permute(0, 2, 3, 1)  # (B, T, 2, C1)
        z, target = picked[:, :, 0], picked[:, :, 1]  # (B, T, C1) each
        h = z @ self.spatial2 + self.spatial2_bias * row0.sum(dim=-1) + self.shift2
        padded = nn.functional.pad(leaky(h, slope2), (0, 0, self.pad2, self.pad2))
        inputs = [padded[:, k : k + frames] for k in range(self.kernel2)] + ([target] if self.residual2 else [])
        out = torch.cat(inputs, dim=-1) @ self.temporal2 + self.bias2
        out = leaky(out if self.residual2 else out + target, slope2_out)
        return out * node_mask[:, :1, None]


class GraphBlockGemm(nn.Module):
    """An eval-mode all-node block (not ``target_only``) for inference export of NodeLayerNorm models
    (MaskedBatchNorm models export through :class:`FoldedEmbedding`).

    The same function as the block up to float rounding, cheaper on large graphs: padded nodes
    are masked in the (B, C, T, N) activations rather than in the (B, T, N, N) adjacency
    (A diag(m) X = A (m ⊙ X); C < N for the 35 node features and 100 objects), and the
    convolutions stay Conv on (B, C, T, N), which onnxruntime runs faster than the training
    path's GEMMs on nodes-last activations.

    Args:
        block: An eval-mode block built without ``target_only``.
    """

    def __init__(self, block: StGcnBlock) -> None:
        super().__init__()
        if block.target_only:
            raise ValueError("GraphBlockGemm needs an all-node block; use FoldedEmbedding for target_only")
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
