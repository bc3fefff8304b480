"""Attention over the concatenated LSTM hidden sequences (Section III-F, form unspecified).

Graph-SIM's paper says only that "the hidden states are concatenated and fed to an attention
layer, which weights the importance of the recurrent features". Our choice
(``AttentionKind.ADDITIVE``): Bahdanau-style additive attention over the T time steps, queried
by the last step,

    e_t = vᵀ tanh(W h_t + U h_T),   α = softmax_t(e),   c = Σ_t α_t h_t,

returning [c, h_T] so the classifier sees both the attended summary and the latest state (as
the attention blocks of SF-GRU's code concatenate context and last state).
``AttentionKind.LAST_STATE`` skips attention and returns h_T alone (an ablation).
"""

from __future__ import annotations

import torch
from torch import nn

from graphsim.train.models.config import AttentionKind


class TemporalAttention(nn.Module):
    """Additive attention over time steps.

    Args:
        features: Width F of each time step's (concatenated) hidden state.
        attention_dim: Width of the scoring layer.
    """

    def __init__(self, features: int, attention_dim: int) -> None:
        super().__init__()
        self.key = nn.Linear(features, attention_dim, bias=True)
        self.query = nn.Linear(features, attention_dim, bias=False)
        self.score = nn.Linear(attention_dim, 1, bias=False)
        self.output_dim = 2 * features

    def forward(self, hidden: torch.Tensor) -> torch.Tensor:
        """(B, T, F) hidden sequence -> (B, 2F) [context, last state]."""
        last = hidden[:, -1, :]
        energy = self.score(torch.tanh(self.key(hidden) + self.query(last)[:, None, :]))  # (B, T, 1)
        weights = torch.softmax(energy, dim=1)
        context = (weights * hidden).sum(dim=1)
        return torch.cat([context, last], dim=-1)


class LastState(nn.Module):
    """No attention: the last time step."""

    def __init__(self, features: int) -> None:
        super().__init__()
        self.output_dim = features

    def forward(self, hidden: torch.Tensor) -> torch.Tensor:
        """(B, T, F) -> (B, F)."""
        return hidden[:, -1, :]


def build_attention(kind: AttentionKind, features: int, attention_dim: int) -> TemporalAttention | LastState:
    """The summary layer named by ``kind``; ``.output_dim`` gives its output width."""
    if kind is AttentionKind.ADDITIVE:
        return TemporalAttention(features, attention_dim)
    return LastState(features)
