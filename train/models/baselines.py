"""The paper's baselines, adapted to bird's-eye-view data (Section V-B).

Social-STGCNN: "modified for action prediction using our architecture" — Graph-SIM's network
(:class:`~graphsim.train.models.graphsim.GraphSimModel`) on location-only nodes (Q = 2) with the
pedestrian-centric 1/d star graph and no clustering. Those inputs come from preprocessing
(:func:`baseline_preprocess`); the network is Graph-SIM's with ``num_node_features = 2``.
The star graph has no self loops, so Graph-SIM's symmetric normalisation would drop every
node's own features from Z = A V W; the baseline therefore defaults to Social-STGCNN's own
kernel, the normalised Laplacian (``AdjacencyNorm.LAPLACIAN``, diagonal 1), as its code does.

SF-GRU (Rasouli et al. 2019): stacked fusion — GRU(256) over the first modality; each next
level runs a GRU(256) over the previous level's output sequence concatenated with the next
modality; the last level's final state feeds a dense sigmoid. BEV data has two of the original
five modalities: the pedestrian trajectory (3D global coordinates instead of 2D boxes, as the
paper modifies it: [x, y, vx, vy]) and the ego motion; :data:`SF_GRU_MISSING_MODALITIES` names
the rest. Order follows the original (box before speed): pedestrian first, then ego.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from graphsim.runtime.preprocessing.config import AdjacencyNorm, Clustering, EdgeWeights, NodeFeatures, PreprocessConfig
from graphsim.train.models.config import ModelConfig
from graphsim.train.models.graphsim import CrossingModel

# Original SF-GRU modalities absent from BEV tracks (no camera images, no poses).
SF_GRU_MISSING_MODALITIES = ("local_box", "local_context", "pose")
SF_GRU_MODALITIES = ("pedestrian_trajectory", "ego_motion")


def baseline_preprocess(
    preprocess: PreprocessConfig, adjacency_norm: AdjacencyNorm = AdjacencyNorm.LAPLACIAN
) -> PreprocessConfig:
    """Social-STGCNN's preprocessing: location nodes, 1/d star graph, no clustering.

    Args:
        preprocess: The Graph-SIM preprocessing to adapt (window, scales, radii are kept).
        adjacency_norm: Kernel normalisation; Social-STGCNN's normalised Laplacian by default.
    """
    return dataclasses.replace(
        preprocess,
        node_features=NodeFeatures.LOCATION,
        edge_weights=EdgeWeights.INVERSE_DISTANCE,
        clustering=Clustering.NONE,
        adjacency_norm=adjacency_norm,
    )


class SfGruModel(CrossingModel):
    """SF-GRU on pedestrian trajectory then ego motion; graph inputs are ignored.

    Args:
        config: Uses ``gru_hidden_size``, ``ped_dynamics`` and ``ego_dynamics``.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(config)
        hidden = config.gru_hidden_size
        self.ped_gru = nn.GRU(len(config.ped_dynamics.columns), hidden, batch_first=True)
        self.ego_gru = nn.GRU(hidden + len(config.ego_dynamics.columns), hidden, batch_first=True)
        self.classifier = nn.Linear(hidden, 1)

    def logits(
        self,
        nodes: torch.Tensor,
        adjacency: torch.Tensor,
        node_mask: torch.Tensor,
        ped_dynamics: torch.Tensor,
        ego_dynamics: torch.Tensor,
    ) -> torch.Tensor:
        """Pre-sigmoid scores (P,); same arguments as :meth:`forward`."""
        del nodes, adjacency, node_mask  # SF-GRU sees no graph; the signature is shared by all models
        ped_seq, _ = self.ped_gru(self.ped_input(ped_dynamics))
        _, final = self.ego_gru(torch.cat([ped_seq, self.ego_input(ego_dynamics)], dim=-1))
        return self.classifier(final[-1])[:, 0]
