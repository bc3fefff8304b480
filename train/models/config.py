"""Architecture configuration of Graph-SIM and its baselines (Section III-F, Section V-B).

Sizes the paper leaves open (method.md item 12: LSTM hidden size, attention form, the first GCN
layer's width) are fields here with documented defaults; the 512-dim graph embedding is the
paper's. Serialised with :mod:`graphsim.runtime.common.configio` into checkpoints and ONNX metadata.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any

from graphsim.runtime.common.configio import check_at_least, from_dict
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.runtime.preprocessing.preprocessor import FeatureSection


class ModelKind(enum.Enum):
    """Which network :func:`graphsim.train.models.registry.build_model` builds."""

    GRAPHSIM = "graphsim"  # two st-gcn layers (node 0 only in layer 2) + 3 LSTMs + attention + dense
    SOCIAL_STGCNN = "social_stgcnn"  # Graph-SIM's architecture on location-only nodes and a 1/d star graph
    SF_GRU = "sf_gru"  # stacked fusion GRUs over pedestrian trajectory, then ego motion


class DynamicsFeatures(enum.Enum):
    """Which columns of a [x, y, vx, vy] dynamics vector feed its LSTM (Tables I and III)."""

    NONE = "none"  # the stream (and its LSTM) is dropped
    LOCATION = "location"  # x, y
    VELOCITY = "velocity"  # vx, vy
    LOCATION_VELOCITY = "location_velocity"  # all four (the paper's complete model)

    @property
    def columns(self) -> tuple[int, ...]:
        """Indices into the 4-vector."""
        return {"none": (), "location": (0, 1), "velocity": (2, 3), "location_velocity": (0, 1, 2, 3)}[self.value]


class AttentionKind(enum.Enum):
    """Form of the attention layer over the concatenated LSTM hidden states (unspecified in III-F)."""

    ADDITIVE = "additive"  # Bahdanau-style additive attention over the T time steps (default)
    LAST_STATE = "last_state"  # no attention: the last time step's concatenated hidden state


class GraphNorm(enum.Enum):
    """Normalisation inside the st-gcn blocks (Social-STGCNN uses BatchNorm2d)."""

    MASKED_BATCH = "masked_batch"  # BatchNorm whose batch statistics exclude padded nodes (default)
    LAYER = "layer"  # per node and frame LayerNorm over channels (independent of the batch)


@dataclass(frozen=True)
class ModelConfig:
    """Architecture hyper-parameters.

    The input sizes (Q node features, T frames) are not fields: they follow from the
    ``PreprocessConfig`` the model is built with (``graphsim.train.models.registry.build_model``).

    Attributes:
        kind: Which network.
        gcn_hidden_channels: Output width of the first st-gcn layer (method.md item 12).
        embedding_dim: Width of the target embedding P (512 in the paper).
        temporal_kernel: Temporal convolution kernel (3 in the paper); odd.
        graph_norm: Normalisation in the st-gcn blocks.
        dropout: Dropout after the temporal convolution (Social-STGCNN's default is 0).
        lstm_hidden_size: Hidden size of each of the three LSTMs (method.md item 12).
        attention: Attention form.
        attention_dim: Width of the additive attention's hidden layer.
        ped_dynamics: Pedestrian dynamics columns; NONE drops the pedestrian LSTM (Graph+Veh.).
        ego_dynamics: Ego dynamics columns; NONE drops the ego LSTM (Graph+Ped.).
        gru_hidden_size: SF-GRU's GRU width (256 as in its code).
        feature_sections_off: Node-feature sections the network does not read (ablation of the
            Graph-SIM layout's sections; empty: all five, the paper). The model drops their columns
            from its input, so it runs on the same prepared windows as the complete model.
    """

    kind: ModelKind = ModelKind.GRAPHSIM
    gcn_hidden_channels: int = 64
    embedding_dim: int = 512
    temporal_kernel: int = 3
    graph_norm: GraphNorm = GraphNorm.MASKED_BATCH
    dropout: float = 0.0
    lstm_hidden_size: int = 128
    attention: AttentionKind = AttentionKind.ADDITIVE
    attention_dim: int = 128
    ped_dynamics: DynamicsFeatures = DynamicsFeatures.LOCATION_VELOCITY
    ego_dynamics: DynamicsFeatures = DynamicsFeatures.LOCATION_VELOCITY
    gru_hidden_size: int = 256
    feature_sections_off: tuple[FeatureSection, ...] = ()

    def __post_init__(self) -> None:
        sizes = ("gcn_hidden_channels", "embedding_dim", "lstm_hidden_size", "attention_dim", "gru_hidden_size")
        check_at_least(self, sizes, 1, "model config")
        if self.temporal_kernel < 1 or self.temporal_kernel % 2 == 0:
            raise GraphsimInputError(f"model config 'temporal_kernel' must be odd and >= 1, got {self.temporal_kernel}")
        if not 0.0 <= self.dropout < 1.0:
            raise GraphsimInputError(f"model config 'dropout' must lie in [0, 1), got {self.dropout}")
        if self.kind is ModelKind.SF_GRU and DynamicsFeatures.NONE in (self.ped_dynamics, self.ego_dynamics):
            raise GraphsimInputError("model config: sf_gru needs both ped_dynamics and ego_dynamics")
        off = self.feature_sections_off
        if len(set(off)) != len(off):
            raise GraphsimInputError(
                f"model config 'feature_sections_off' names a section twice: {[s.value for s in off]}"
            )
        if off and self.kind is ModelKind.SF_GRU:
            raise GraphsimInputError("model config 'feature_sections_off': sf_gru reads no node features")


# Keys of model configs stored before the input sizes were derived from the preprocessing (the
# shipped models' metadata and older checkpoints carry them): checked against it, then dropped.
LEGACY_INPUT_KEYS = ("num_node_features", "window_frames")


def stored_model_config(data: dict[str, Any], preprocess: PreprocessConfig, where: str = "model_config") -> ModelConfig:
    """A stored (checkpoint / metadata) model config, validated like any config file.

    Raises:
        GraphsimInputError: An unknown key, a bad value, or a legacy input size (``num_node_features``,
            ``window_frames``) that differs from what ``preprocess`` produces, naming the key.
    """
    fields = dict(data)
    for key in LEGACY_INPUT_KEYS:
        if key in fields:
            stored, produced = fields.pop(key), getattr(preprocess, key)
            if stored != produced:
                raise GraphsimInputError(f"{where}.{key}={stored} but the preprocessing produces {key}={produced}")
    return from_dict(ModelConfig, fields, where)


# Named architectures. "paper" is Section III-F as written (512-dim target embedding). "compact"
# deviates from the paper for the edge latency budget (a (20 targets, 100 objects) frame in a few
# ms on one core): the 512x512x3 temporal conv of the second st-gcn layer and the
# 512-input graph LSTM cost ~6 M MACs per target; 128 / 64 widths cut that ~6x. "narrow" halves
# compact again: with map context for the target it is the shipped default, the best out-of-distribution
# model measured within the frame budget (quality against latency: docs/results.md).
MODEL_PRESETS: dict[str, ModelConfig] = {
    "paper": ModelConfig(),
    "compact": ModelConfig(gcn_hidden_channels=32, embedding_dim=128, lstm_hidden_size=64, attention_dim=64),
    "narrow": ModelConfig(gcn_hidden_channels=16, embedding_dim=64, lstm_hidden_size=32, attention_dim=32),
}
