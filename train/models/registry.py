"""Model construction and input-normalisation fitting for every model kind."""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import torch
from torch import nn

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import NodeFeatures, PreprocessConfig
from graphsim.runtime.preprocessing.inputs import GraphInputs
from graphsim.train.models.baselines import SfGruModel
from graphsim.train.models.calibrated import CalibratedModel
from graphsim.train.models.config import GraphNorm, ModelConfig, ModelKind
from graphsim.train.models.graphsim import GraphSimModel
from graphsim.train.nn.gcn import FoldedEmbedding, GraphBlockGemm, fold_block_norms
from graphsim.train.nn.normalization import DynamicsNormalizer


def build_model(config: ModelConfig, preprocess: PreprocessConfig) -> nn.Module:
    """The network for ``config.kind`` on the inputs ``preprocess`` produces (its Q node features);
    ``forward(nodes, adjacency, node_mask, ped_dynamics, ego_dynamics) -> (P,) probability`` and
    ``logits(...)`` for every kind.

    Raises:
        GraphsimInputError: Social-STGCNN on another node layout than location-only nodes.
    """
    if config.kind is ModelKind.SF_GRU:
        return SfGruModel(config)
    if config.kind is ModelKind.SOCIAL_STGCNN and preprocess.node_features is not NodeFeatures.LOCATION:
        raise GraphsimInputError(
            f"social_stgcnn uses location-only nodes (node_features 'location'), got '{preprocess.node_features.value}'"
        )
    # Social-STGCNN is Graph-SIM's network on location-only nodes (the paper's adaptation).
    return GraphSimModel(config, preprocess.num_node_features)


class GraphSimInference(GraphSimModel):
    """A Graph-SIM model whose two st-gcn layers run as one :class:`graphsim.train.nn.gcn.FoldedEmbedding`
    (inference only, built by :func:`inference_copy`).

    Args:
        model: A trained :class:`GraphSimModel` with MaskedBatchNorm st-gcn blocks (not modified).
    """

    def __init__(self, model: GraphSimModel) -> None:
        super().__init__(model.config, model.num_node_features)
        self.load_state_dict(model.state_dict())
        self.eval()
        self.embedding = FoldedEmbedding(fold_block_norms(self.gcn1), fold_block_norms(self.gcn2))
        del self.gcn1, self.gcn2

    def embed_target(self, nodes: torch.Tensor, adjacency: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
        """As :meth:`GraphSimModel.embed_target`: (B, T, N, Q') -> (B, T, embedding_dim)."""
        return self.embedding(nodes, adjacency, node_mask)


def inference_copy(model: nn.Module) -> nn.Module:
    """An eval-mode copy of ``model`` rewritten for inference export, the same function up to float
    rounding: with MaskedBatchNorm, the BatchNorms folded into the convolutions and both st-gcn layers
    laid out for onnxruntime (:class:`GraphSimInference`); with NodeLayerNorm only the all-node layer
    becomes a :class:`graphsim.train.nn.gcn.GraphBlockGemm`. Kinds without st-gcn layers are copied as they are;
    a :class:`CalibratedModel` keeps its calibration around the rewritten network."""
    if isinstance(model, CalibratedModel):
        return CalibratedModel(inference_copy(model.network), model.scale, model.bias, model.description).eval()
    if isinstance(model, GraphSimModel) and model.config.graph_norm is GraphNorm.MASKED_BATCH:
        return GraphSimInference(model)
    folded = copy.deepcopy(model).eval()
    if isinstance(folded, GraphSimModel):  # NodeLayerNorm: nothing to fold (data-dependent statistics)
        folded.gcn1 = GraphBlockGemm(folded.gcn1)
    return folded


def _dynamics_arrays(batch: GraphInputs | Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(batch, GraphInputs):
        ped, ego = batch.ped_dynamics, batch.ego_dynamics
    else:
        ped, ego = batch["ped_dynamics"], batch["ego_dynamics"]
    as_np = [x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x) for x in (ped, ego)]
    return as_np[0].reshape(-1, as_np[0].shape[-1]), as_np[1].reshape(-1, as_np[1].shape[-1])


def fit_input_normalization(model: nn.Module, batches: Iterable[GraphInputs | Mapping[str, Any]]) -> None:
    """Fit the dynamics normalisers (per-feature mean / std over all windows and frames).

    Call once on the training windows before training; the statistics are buffers, so they
    are saved with the state dict and baked into the exported ONNX graph.

    Args:
        model: A model from :func:`build_model`.
        batches: Training batches: ``GraphInputs`` or mappings with ``ped_dynamics`` and
            ``ego_dynamics`` ((P, T, 4) arrays or tensors).

    Raises:
        ValueError: ``batches`` is empty.
    """
    sums = np.zeros((2, 4))
    squares = np.zeros((2, 4))
    count = 0
    for batch in batches:
        for k, arr in enumerate(_dynamics_arrays(batch)):
            arr = arr.astype(np.float64)
            sums[k] += arr.sum(axis=0)
            squares[k] += (arr**2).sum(axis=0)
        count += arr.shape[0]
    if count == 0:
        raise ValueError("fit_input_normalization: no training windows")
    mean = sums / count
    std = np.sqrt(np.maximum(squares / count - mean**2, 0.0))
    normalizers: list[DynamicsNormalizer] = [model.ped_normalizer, model.ego_normalizer]
    for k, normalizer in enumerate(normalizers):
        normalizer.set_statistics(torch.from_numpy(mean[k]), torch.from_numpy(std[k]))
