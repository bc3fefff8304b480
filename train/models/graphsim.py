"""Graph-SIM's prediction network (Section III-F).

Two st-gcn layers over the per-frame graphs give the target's 512-dim embedding P over the T
frames; the second layer is computed for node 0 (the target) only. Three LSTMs run over P, the
target pedestrian's dynamics and the ego vehicle's dynamics; their hidden sequences are
concatenated, summarised by the attention layer (:mod:`graphsim.train.nn.attention`) and
classified by a dense layer with a sigmoid. Either dynamics stream can be dropped
(``DynamicsFeatures.NONE``: Table I's Graph+Veh. / Graph+Ped.) or restricted to locations or
velocities (Table III).
"""

from __future__ import annotations

import torch
from torch import nn

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.preprocessor import SECTION_COLUMNS, FeatureSection
from graphsim.train.models.config import DynamicsFeatures, ModelConfig
from graphsim.train.nn.attention import build_attention
from graphsim.train.nn.gcn import StGcnBlock
from graphsim.train.nn.normalization import DynamicsNormalizer


def kept_node_columns(num_node_features: int, sections_off: tuple[FeatureSection, ...]) -> list[int]:
    """Columns of the (…, Q) node features the network reads: all but those of ``sections_off``
    (columns after the layout's 35, the map context, are always kept).

    Raises:
        GraphsimInputError: Sections off on a layout without sections (Q < 35), or no column left.
    """
    if sections_off and num_node_features < SECTION_COLUMNS:
        raise GraphsimInputError(
            f"feature_sections_off needs the Graph-SIM node layout ({SECTION_COLUMNS} columns), got {num_node_features}"
        )
    dropped = {c for section in sections_off for c in section.columns}
    kept = [c for c in range(num_node_features) if c not in dropped]
    if not kept:
        raise GraphsimInputError("feature_sections_off switches off every node feature")
    return kept


def dynamics_slice(features: DynamicsFeatures) -> slice:
    """Contiguous slice of the [x, y, vx, vy] columns ``features`` selects (non-empty)."""
    cols = features.columns
    return slice(cols[0], cols[-1] + 1)


class LogitModel(nn.Module):
    """A module whose :meth:`forward` is the sigmoid of its :meth:`logits` (every model, and a model
    with its calibration: :class:`~graphsim.train.models.calibrated.CalibratedModel`)."""

    def logits(self, *inputs: torch.Tensor) -> torch.Tensor:
        """Pre-sigmoid scores (P,) of :meth:`forward`'s inputs."""
        raise NotImplementedError

    def forward(
        self,
        nodes: torch.Tensor,
        adjacency: torch.Tensor,
        node_mask: torch.Tensor,
        ped_dynamics: torch.Tensor,
        ego_dynamics: torch.Tensor,
    ) -> torch.Tensor:
        """Crossing probability per target.

        Args:
            nodes: (P, T, N, Q) float32 node features (node 0 = target).
            adjacency: (P, T, N, N) float32 adjacency per frame.
            node_mask: (P, N) float32, 1 real / 0 padding.
            ped_dynamics: (P, T, 4) float32 target [x, y, vx, vy].
            ego_dynamics: (P, T, 4) float32 ego [x, y, vx, vy].

        Returns:
            (P,) probabilities in [0, 1].
        """
        return torch.sigmoid(self.logits(nodes, adjacency, node_mask, ped_dynamics, ego_dynamics))


class CrossingModel(LogitModel):
    """Base of every model: subclasses define :meth:`logits`; :meth:`forward` is its sigmoid.

    Every model has the two dynamics normalisers (fitted on the training data by
    :func:`graphsim.train.models.registry.fit_input_normalization`) and reads the columns of the
    dynamics its config selects through :meth:`ped_input` / :meth:`ego_input`.

    Args:
        config: Architecture (``ped_dynamics`` / ``ego_dynamics`` choose the columns).
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.ped_normalizer = DynamicsNormalizer()
        self.ego_normalizer = DynamicsNormalizer()

    def ped_input(self, ped_dynamics: torch.Tensor) -> torch.Tensor:
        """(P, T, 4) target [x, y, vx, vy] -> (P, T, C) normalised columns of ``config.ped_dynamics``."""
        return self.ped_normalizer(ped_dynamics)[..., dynamics_slice(self.config.ped_dynamics)]

    def ego_input(self, ego_dynamics: torch.Tensor) -> torch.Tensor:
        """(P, T, 4) ego [x, y, vx, vy] -> (P, T, C) normalised columns of ``config.ego_dynamics``."""
        return self.ego_normalizer(ego_dynamics)[..., dynamics_slice(self.config.ego_dynamics)]


class GraphSimModel(CrossingModel):
    """Graph-SIM (and, on location-only nodes, the adapted Social-STGCNN).

    Args:
        config: Architecture; ``kind`` is not checked here (see ``build_model``).
        num_node_features: Q, the preprocessing's ``PreprocessConfig.num_node_features``.
    """

    def __init__(self, config: ModelConfig, num_node_features: int) -> None:
        super().__init__(config)
        self.num_node_features = num_node_features
        kept = kept_node_columns(num_node_features, config.feature_sections_off)
        # Derived from the config, so not part of the state dict; a constant of the exported graph.
        columns = torch.tensor(kept, dtype=torch.int64) if config.feature_sections_off else None
        self.register_buffer("node_columns", columns, persistent=False)
        self.gcn1 = StGcnBlock(
            len(kept),
            config.gcn_hidden_channels,
            config.temporal_kernel,
            config.graph_norm,
            config.dropout,
        )
        self.gcn2 = StGcnBlock(
            config.gcn_hidden_channels,
            config.embedding_dim,
            config.temporal_kernel,
            config.graph_norm,
            config.dropout,
            target_only=True,
        )
        hidden = config.lstm_hidden_size
        self.graph_lstm = nn.LSTM(config.embedding_dim, hidden, batch_first=True)
        self.ped_lstm = self._dynamics_lstm(config.ped_dynamics, hidden)
        self.ego_lstm = self._dynamics_lstm(config.ego_dynamics, hidden)
        streams = 1 + (self.ped_lstm is not None) + (self.ego_lstm is not None)
        self.attention = build_attention(config.attention, streams * hidden, config.attention_dim)
        self.classifier = nn.Linear(self.attention.output_dim, 1)

    @staticmethod
    def _dynamics_lstm(features: DynamicsFeatures, hidden: int) -> nn.LSTM | None:
        if features is DynamicsFeatures.NONE:
            return None
        return nn.LSTM(len(features.columns), hidden, batch_first=True)

    def node_input(self, nodes: torch.Tensor) -> torch.Tensor:
        """(B, T, N, Q) node features -> (B, T, N, Q') the columns the network reads
        (``config.feature_sections_off`` dropped; Q' = Q without any)."""
        return nodes if self.node_columns is None else nodes.index_select(-1, self.node_columns)

    def embed_target(self, nodes: torch.Tensor, adjacency: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        """The target embedding P.

        Args:
            nodes: (B, T, N, Q') node features (:meth:`node_input`).
            adjacency: (B, T, N, N) adjacency per frame.
            node_mask: (B, N) real-node mask.

        Returns:
            (B, T, embedding_dim).
        """
        x = nodes.permute(0, 3, 1, 2)  # (B, Q, T, N)
        h1 = self.gcn1(x, adjacency, node_mask)
        p = self.gcn2(h1, adjacency, node_mask)  # (B, 512, T, 1)
        return p[..., 0].permute(0, 2, 1)

    def logits(
        self,
        nodes: torch.Tensor,
        adjacency: torch.Tensor,
        node_mask: torch.Tensor,
        ped_dynamics: torch.Tensor,
        ego_dynamics: torch.Tensor,
    ) -> torch.Tensor:
        """Pre-sigmoid scores (B,) for BCE-with-logits; arguments as in :meth:`forward`."""
        sequences = [self.graph_lstm(self.embed_target(self.node_input(nodes), adjacency, node_mask))[0]]
        if self.ped_lstm is not None:
            sequences.append(self.ped_lstm(self.ped_input(ped_dynamics))[0])
        if self.ego_lstm is not None:
            sequences.append(self.ego_lstm(self.ego_input(ego_dynamics))[0])
        summary = self.attention(torch.cat(sequences, dim=-1))
        return self.classifier(summary)[:, 0]
