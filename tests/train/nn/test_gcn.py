import pytest
import torch
from torch import nn

from graphsim.train.models.config import GraphNorm
from graphsim.train.nn.gcn import (
    FoldedEmbedding,
    GraphBlockGemm,
    StGcnBlock,
    fold_block_norms,
    graph_aggregate,
    graph_conv,
    temporal_conv,
)
from graphsim.train.nn.normalization import ChannelShift, MaskedBatchNorm

torch.set_num_threads(1)


def _randomise_running_stats(module: nn.Module, seed: int = 0) -> None:
    gen = torch.Generator().manual_seed(seed)
    for sub in module.modules():
        if isinstance(sub, MaskedBatchNorm):
            sub.running_mean.copy_(torch.randn(sub.running_mean.shape, generator=gen))
            sub.running_var.copy_(torch.rand(sub.running_var.shape, generator=gen) + 0.5)
            with torch.no_grad():
                sub.weight.copy_(torch.randn(sub.weight.shape, generator=gen))
                sub.bias.copy_(torch.randn(sub.bias.shape, generator=gen))


def _pad(x, adjacency, mask, extra, junk=True):
    """Append ``extra`` padded nodes: junk (or zero) features, isolated with 1 on the diagonal, mask 0."""
    b, c, t, n = x.shape
    pad_x = torch.randn(b, c, t, extra) * 100 if junk else torch.zeros(b, c, t, extra)
    x2 = torch.cat([x, pad_x], dim=3)
    adj2 = torch.zeros(b, t, n + extra, n + extra)
    adj2[:, :, :n, :n] = adjacency
    idx = torch.arange(n, n + extra)
    adj2[:, :, idx, idx] = 1.0
    mask2 = torch.cat([mask, torch.zeros(b, extra)], dim=1)
    return x2, adj2, mask2


def test_graph_aggregate_is_a_times_v():
    x = torch.tensor([[1.0, 2.0, 3.0]]).reshape(1, 1, 3, 1)  # (B, T, N, C)
    a = torch.tensor([[1.0, 0.5, 0.0], [0.5, 1.0, 0.0], [0.0, 0.0, 1.0]]).reshape(1, 1, 3, 3)
    out = graph_aggregate(x, a)
    assert torch.allclose(out.flatten(), torch.tensor([2.0, 2.5, 3.0]))
    # row 0 only
    assert torch.allclose(graph_aggregate(x, a[:, :, :1, :]).flatten(), torch.tensor([2.0]))


def _conv_reference(x, conv):
    """``conv`` applied in its own (B, C, T, N) layout to nodes-last ``x``, result nodes-last."""
    return conv(x.permute(0, 3, 1, 2)).permute(0, 2, 3, 1)


def test_graph_conv_with_identity_adjacency_equals_1x1_conv():
    torch.manual_seed(0)
    block = StGcnBlock(6, 8)
    x = torch.randn(2, 5, 4, 6)  # (B, T, N, C)
    eye = torch.eye(4).expand(2, 5, 4, 4)
    reference = _conv_reference(x, block.spatial)
    for aggregate_first in (False, True):
        assert torch.allclose(graph_conv(x, eye, block.spatial, aggregate_first), reference, atol=1e-6)
    # and the conv is Z = V W + b: a per-node linear map
    w = block.spatial.weight[:, :, 0, 0]
    manual = torch.einsum("oc,btnc->btno", w, x) + block.spatial.bias
    assert torch.allclose(reference, manual, atol=1e-5)


@pytest.mark.parametrize(("c_in", "c_out"), [(3, 8), (8, 3)])
def test_graph_conv_orders_agree(c_in, c_out):
    torch.manual_seed(4)
    conv = nn.Conv2d(c_in, c_out, 1)
    x = torch.randn(2, 5, 6, c_in)
    adj = torch.rand(2, 5, 6, 6)
    reference = torch.einsum("btij,btjc->btic", adj, _conv_reference(x, conv))
    assert torch.allclose(graph_conv(x, adj, conv, aggregate_first=False), reference, atol=1e-6)
    assert torch.allclose(graph_conv(x, adj, conv, aggregate_first=True), reference, atol=1e-5)
    # only row 0
    got = graph_conv(x, adj[:, :, :1], conv, aggregate_first=True)
    assert torch.allclose(got, reference[:, :, :1], atol=1e-5)


@pytest.mark.parametrize("kernel", [1, 3, 5])
def test_temporal_conv_equals_the_conv2d_over_frames(kernel):
    torch.manual_seed(5)
    conv = nn.Conv2d(6, 4, (kernel, 1), padding=((kernel - 1) // 2, 0))
    x = torch.randn(3, 5, 7, 6)  # (B, T, N, C)
    assert torch.allclose(temporal_conv(x, conv), _conv_reference(x, conv), atol=1e-5)


@pytest.mark.parametrize("target_only", [False, True])
@pytest.mark.parametrize("c_in, c_out", [(4, 4), (4, 9), (9, 4)])
def test_block_matches_the_conv_layout_reference_in_training(c_in, c_out, target_only):
    """The nodes-last block computes Social-STGCNN's (B, C, T, N) st-gcn: same outputs, same
    parameter gradients and the same running statistics, up to float rounding."""
    torch.manual_seed(6)
    block = StGcnBlock(c_in, c_out, target_only=target_only).train()
    _randomise_running_stats(block)
    x = torch.randn(3, c_in, 5, 6)
    adj = torch.rand(3, 5, 6, 6)
    mask = torch.ones(3, 6)
    mask[1, 4:] = 0
    out = block(x, adj, mask)
    params = dict(block.named_parameters())
    grads = torch.autograd.grad(
        (out * torch.randn(out.shape, generator=torch.Generator().manual_seed(0))).sum(), list(params.values())
    )
    ref = _conv_layout_block(block, x, adj, mask)
    ref_grads = torch.autograd.grad(
        (ref * torch.randn(ref.shape, generator=torch.Generator().manual_seed(0))).sum(), list(params.values())
    )
    assert torch.allclose(out, ref, atol=1e-5)
    for name, g, rg in zip(params, grads, ref_grads, strict=True):
        assert torch.allclose(g, rg, atol=1e-4), name


def _conv_layout_block(block, x, adj, mask):
    """The st-gcn block written in Social-STGCNN's (B, C, T, N) layout with nn.Conv2d and an einsum
    aggregation (the form this repository trained with before the nodes-last rewrite); the
    MaskedBatchNorms run in their (B, C, T, N) form without touching the running statistics."""
    adj = adj * mask[:, None, None, :]
    if block.target_only:
        adj, x_out, out_mask = adj[:, :, :1], x[..., :1], mask[:, :1]
    else:
        x_out, out_mask = x, mask

    def norm(module, h):
        saved = (module.running_mean.clone(), module.running_var.clone())
        out = module(h, out_mask)
        module.running_mean.copy_(saved[0])
        module.running_var.copy_(saved[1])
        return out

    h = torch.einsum("btij,bctj->bcti", adj, block.spatial(x) - block.spatial.bias[None, :, None, None])
    h = h + block.spatial.bias[None, :, None, None] * adj.sum(dim=-1)[:, None]
    h = block.act1(norm(block.norm1, h))
    h = norm(block.norm2, block.temporal(h))
    res = x_out if block.residual_conv is None else norm(block.residual_norm, block.residual_conv(x_out))
    return block.act_out(h + res) * out_mask[:, None, None, :]


@pytest.mark.parametrize("norm", [GraphNorm.MASKED_BATCH, GraphNorm.LAYER])
def test_target_only_block_equals_row_0_of_full_block(norm):
    torch.manual_seed(1)
    full = StGcnBlock(6, 10, norm=norm)
    _randomise_running_stats(full)
    target = StGcnBlock(6, 10, norm=norm, target_only=True)
    target.load_state_dict(full.state_dict())
    full.eval()
    target.eval()
    x = torch.randn(3, 6, 5, 7)
    adj = torch.rand(3, 5, 7, 7)
    mask = torch.ones(3, 7)
    mask[1, 5:] = 0
    out_full = full(x, adj, mask)
    out_target = target(x, adj, mask)
    assert out_target.shape == (3, 10, 5, 1)
    assert torch.allclose(out_target[..., 0], out_full[..., 0], atol=1e-5)


@pytest.mark.parametrize("target_only", [False, True])
@pytest.mark.parametrize("norm", [GraphNorm.MASKED_BATCH, GraphNorm.LAYER])
@pytest.mark.parametrize("training", [False, True])
def test_padded_nodes_change_nothing_in_block(target_only, norm, training):
    torch.manual_seed(2)
    block = StGcnBlock(4, 6, norm=norm, target_only=target_only)
    _randomise_running_stats(block)
    twin = StGcnBlock(4, 6, norm=norm, target_only=target_only)
    twin.load_state_dict(block.state_dict())
    block.train(training)
    twin.train(training)
    x = torch.randn(2, 4, 5, 3)
    adj = torch.rand(2, 5, 3, 3)
    mask = torch.ones(2, 3)
    out = block(x, adj, mask)
    x2, adj2, mask2 = _pad(x, adj, mask, extra=4)
    out2 = twin(x2, adj2, mask2)
    n_out = out.shape[3]
    assert torch.allclose(out, out2[..., :n_out], atol=1e-6)
    assert torch.all(out2[..., n_out:] == 0)
    # batch statistics (and hence running statistics) ignore padded nodes
    for name, buf in block.state_dict().items():
        assert torch.allclose(buf.float(), twin.state_dict()[name].float(), atol=1e-6), name


def test_masked_batch_norm_without_padding_equals_batchnorm2d():
    torch.manual_seed(3)
    ours, ref = MaskedBatchNorm(5), nn.BatchNorm2d(5)
    ours.train()
    ref.train()
    for _ in range(3):
        x = torch.randn(4, 5, 6, 7) * 3 + 1
        assert torch.allclose(ours(x, torch.ones(4, 7)), ref(x), atol=1e-5)
    assert torch.allclose(ours.running_mean, ref.running_mean, atol=1e-6)
    assert torch.allclose(ours.running_var, ref.running_var, atol=1e-5)
    ours.eval()
    ref.eval()
    x = torch.randn(2, 5, 3, 4)
    assert torch.allclose(ours(x, torch.ones(2, 4)), ref(x), atol=1e-5)


@pytest.mark.parametrize("c_in, c_out", [(4, 4), (4, 9), (9, 4)])
@pytest.mark.parametrize("target_only", [False, True])
def test_folded_block_equals_eval_block_and_has_no_batch_norm(c_in, c_out, target_only):
    torch.manual_seed(4)
    block = StGcnBlock(c_in, c_out, target_only=target_only)
    _randomise_running_stats(block)
    block.eval()
    folded = fold_block_norms(block)
    assert not any(isinstance(m, MaskedBatchNorm) for m in folded.modules())
    assert folded.norm1.shift is not None and folded.norm2.shift is None
    x = torch.randn(3, c_in, 5, 6) * 2
    adj = torch.rand(3, 5, 6, 6)
    mask = torch.ones(3, 6)
    mask[2, 4:] = 0
    with torch.no_grad():
        want = block(x, adj, mask)
        got = folded(x, adj, mask)
    assert torch.allclose(got, want, atol=1e-5)
    assert not torch.allclose(got, StGcnBlock(c_in, c_out, target_only=target_only).eval()(x, adj, mask))
    # the source block is untouched
    assert isinstance(block.norm1, MaskedBatchNorm) and block.training is False


def test_layer_norm_block_is_not_folded():
    block = StGcnBlock(4, 6, norm=GraphNorm.LAYER).eval()
    folded = fold_block_norms(block)
    assert not any(isinstance(m, ChannelShift) for m in folded.modules())
    x, adj, mask = torch.randn(2, 4, 5, 3), torch.rand(2, 5, 3, 3), torch.ones(2, 3)
    with torch.no_grad():
        assert torch.equal(folded(x, adj, mask), block(x, adj, mask))


@pytest.mark.parametrize("q, c1, c2, kernel", [(4, 9, 12, 3), (4, 4, 4, 3), (9, 4, 9, 5), (4, 9, 9, 1)])
def test_folded_embedding_equals_the_two_blocks(q, c1, c2, kernel):
    torch.manual_seed(6)
    block1 = StGcnBlock(q, c1, temporal_kernel=kernel)
    block2 = StGcnBlock(c1, c2, temporal_kernel=kernel, target_only=True)
    for k, block in enumerate((block1, block2)):
        _randomise_running_stats(block, seed=k)
        with torch.no_grad():  # distinct slopes, negative ones included: PReLU -> LeakyReLU must keep each
            block.act1.weight.fill_(-0.3 + k)
            block.act_out.weight.fill_(0.1 + k)
        block.eval()
    embedding = FoldedEmbedding(fold_block_norms(block1), fold_block_norms(block2))
    x = torch.randn(3, q, 5, 6) * 2
    adj = torch.rand(3, 5, 6, 6)
    mask = torch.ones(3, 6)
    mask[1, 3:] = 0
    mask[2, 0] = 0  # a padded target gives 0
    x2, adj2, mask2 = _pad(x, adj, mask, extra=2)  # junk padded nodes change nothing either
    with torch.no_grad():
        want = block2(block1(x2, adj2, mask2), adj2, mask2)[..., 0].transpose(1, 2)  # (B, T, C2)
        got = embedding(x2.permute(0, 2, 3, 1), adj2, mask2)  # nodes arrive as (B, T, N, Q)
    assert got.shape == want.shape == (3, 5, c2)
    assert torch.allclose(got, want, atol=1e-5)
    assert torch.all(got[2] == 0)
    with pytest.raises(ValueError, match="all-node block then a target_only"):
        FoldedEmbedding(fold_block_norms(block2), fold_block_norms(block1))
    with pytest.raises(ValueError, match="MaskedBatchNorm"):
        layer = StGcnBlock(q, c1, norm=GraphNorm.LAYER)
        FoldedEmbedding(fold_block_norms(layer), fold_block_norms(block2))


@pytest.mark.parametrize("c_in, c_out", [(4, 4), (4, 9), (9, 4)])
@pytest.mark.parametrize("norm", [GraphNorm.MASKED_BATCH, GraphNorm.LAYER])
def test_graph_block_gemm_equals_the_all_node_block(c_in, c_out, norm):
    torch.manual_seed(7)
    block = StGcnBlock(c_in, c_out, norm=norm)
    _randomise_running_stats(block)
    block.eval()
    gemm = GraphBlockGemm(fold_block_norms(block))
    x = torch.randn(3, c_in, 5, 6) * 2
    adj = torch.rand(3, 5, 6, 6)
    mask = torch.ones(3, 6)
    mask[1, 3:] = 0
    x2, adj2, mask2 = _pad(x, adj, mask, extra=2)  # junk padded nodes change nothing either
    with torch.no_grad():
        want = block(x2, adj2, mask2)
        got = gemm(x2, adj2, mask2)
    assert torch.allclose(got, want, atol=1e-5)
    assert torch.all(got[..., 6:] == 0)
    with pytest.raises(ValueError, match="all-node"):
        GraphBlockGemm(fold_block_norms(StGcnBlock(c_in, c_out, target_only=True)))
