"""The model's input arrays and the metadata an exported model carries.

This is the contract between preprocessing (``graphsim.runtime.preprocessing.preprocessor``), training
(``graphsim.train``), export (``graphsim.export``) and the predictor: the arrays of
:class:`GraphInputs` are fed to the ONNX model by name, unchanged.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from graphsim.runtime import PREPROCESS_VERSION, __version__
from graphsim.runtime.common.configio import from_dict
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import PreprocessConfig

INPUT_NAMES = ("nodes", "adjacency", "node_mask", "ped_dynamics", "ego_dynamics")
OUTPUT_NAME = "probability"
DYNAMICS_DIM = 4


@dataclass(frozen=True)
class GraphInputs:
    """Model inputs for P target pedestrians of one frame, padded to N nodes.

    Node 0 of every target is the target itself; with ``ego_always_node`` node 1 is the ego.
    Padded nodes have zero features, zero adjacency rows/columns (1 on the diagonal) and mask 0.

    Attributes:
        target_track_ids: (P,) track id of each target pedestrian.
        nodes: (P, T, N, Q) float32 node features (Section III-D; Q = 35 or 2).
        adjacency: (P, T, N, N) float32 adjacency per frame, normalised per the config.
        node_mask: (P, N) float32, 1 for real nodes and 0 for padding.
        ped_dynamics: (P, T, 4) float32 target [x, y, vx, vy] (Section III-F).
        ego_dynamics: (P, T, 4) float32 ego [x, y, vx, vy].
        node_columns: (P, N) int64 window column of each node, -1 for padding; with
            ``window_track_ids`` it names the nodes (see :attr:`node_track_ids`). ``None`` when
            the inputs were not built from a window (e.g. a training batch).
        window_track_ids: (U,) track id of each window column.
    """

    target_track_ids: tuple[str, ...]
    nodes: np.ndarray
    adjacency: np.ndarray
    node_mask: np.ndarray
    ped_dynamics: np.ndarray
    ego_dynamics: np.ndarray
    node_columns: np.ndarray | None = field(default=None, repr=False)
    window_track_ids: tuple[str, ...] = field(default=(), repr=False)

    def __post_init__(self) -> None:
        p = len(self.target_track_ids)
        if self.nodes.ndim != 4 or self.nodes.shape[0] != p:
            raise GraphsimInputError(f"nodes must be (P={p}, T, N, Q), got {self.nodes.shape}")
        _, t, n, _ = self.nodes.shape
        expected = {
            "adjacency": (p, t, n, n),
            "node_mask": (p, n),
            "ped_dynamics": (p, t, DYNAMICS_DIM),
            "ego_dynamics": (p, t, DYNAMICS_DIM),
        }
        for name, shape in expected.items():
            arr = getattr(self, name)
            if arr.shape != shape:
                raise GraphsimInputError(f"{name} must be {shape}, got {arr.shape}")
        for name in INPUT_NAMES:
            if getattr(self, name).dtype != np.float32:
                raise GraphsimInputError(f"{name} must be float32, got {getattr(self, name).dtype}")
        if self.node_columns is not None and self.node_columns.shape != (p, n):
            raise GraphsimInputError(f"node_columns must be {(p, n)}, got {self.node_columns.shape}")

    @functools.cached_property
    def node_track_ids(self) -> tuple[tuple[str, ...], ...]:
        """Per target, the track id of each real node (length <= N); () without ``node_columns``.

        Built on first access: the predictor never needs it, so preprocessing does not pay for it.
        """
        if self.node_columns is None:
            return ()
        ids = self.window_track_ids
        return tuple(tuple(ids[c] for c in row if c >= 0) for row in self.node_columns.tolist())

    def target(self, j: int) -> GraphInputs:
        """Target ``j`` alone, cut to its own node count: the arrays ``prepare`` gives for that
        target on its own (the padding to the other targets' node count removed)."""
        n = int(np.count_nonzero(self.node_mask[j]))  # real nodes come first, padding after
        columns = None if self.node_columns is None else self.node_columns[j : j + 1, :n]
        return GraphInputs(
            target_track_ids=self.target_track_ids[j : j + 1],
            nodes=self.nodes[j : j + 1, :, :n],
            adjacency=self.adjacency[j : j + 1, :, :n, :n],
            node_mask=self.node_mask[j : j + 1, :n],
            ped_dynamics=self.ped_dynamics[j : j + 1],
            ego_dynamics=self.ego_dynamics[j : j + 1],
            node_columns=columns,
            window_track_ids=self.window_track_ids,
        )

    @property
    def num_targets(self) -> int:
        """P."""
        return len(self.target_track_ids)

    def feeds(self) -> dict[str, np.ndarray]:
        """The arrays keyed by ONNX input name."""
        return {name: getattr(self, name) for name in INPUT_NAMES}


METADATA_PREFIX = "graphsim."
# the post-hoc calibration an export folded into the graph; informational: the output is already calibrated
CALIBRATION_KEY = METADATA_PREFIX + "calibration"
DEFAULT_THRESHOLD = 0.5  # models exported before thresholds were chosen on validation data


@dataclass(frozen=True)
class ModelMetadata:
    """What an exported model carries so the runtime can run it without its training run.

    Stored as ONNX ``metadata_props`` with keys ``graphsim.<field>``.

    Attributes:
        model_id: Human-readable identifier, copied into ``CrossingPredictions.model_id``.
        preprocess: The preprocessing config the model was trained with (feature scales included).
        preprocess_version: ``graphsim.runtime.PREPROCESS_VERSION`` at export.
        threshold: ``crossing = probability >= threshold``; 0.5 for models exported without one.
        threshold_rule: How the threshold was chosen (e.g. ``val_max_f1``: max F1 on the
            validation split; ``fixed``: set by hand); ``fixed`` for models without the key.
        model_config: The model architecture config (opaque to the runtime).
        training_data_hash: Hash of the training windows.
        graphsim_version: Package version at export.
        calibration: The post-hoc logit calibration folded into the graph (JSON object of
            ``graphsim.train.fit.calibration.LogitCalibration.to_json_dict``; informational, the
            output is already calibrated); ``None`` for models without the key.
    """

    model_id: str
    preprocess: PreprocessConfig
    threshold: float = DEFAULT_THRESHOLD
    threshold_rule: str = "fixed"
    preprocess_version: int = PREPROCESS_VERSION
    model_config: dict = field(default_factory=dict)
    training_data_hash: str = ""
    graphsim_version: str = __version__
    calibration: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.threshold <= 1.0:
            raise GraphsimInputError(f"threshold must lie in [0, 1], got {self.threshold}")
        if self.calibration is not None and not isinstance(self.calibration, dict):
            raise GraphsimInputError(f"calibration must be a JSON object, got {type(self.calibration).__name__}")

    def to_props(self) -> dict[str, str]:
        """ONNX ``metadata_props`` (string → string)."""
        cfg = self.preprocess
        props = {
            METADATA_PREFIX + "model_id": self.model_id,
            METADATA_PREFIX + "preprocess_config": json.dumps(cfg.to_stable_dict(), sort_keys=True),
            METADATA_PREFIX + "preprocess_version": str(self.preprocess_version),
            METADATA_PREFIX + "threshold": repr(float(self.threshold)),
            METADATA_PREFIX + "threshold_rule": self.threshold_rule,
            METADATA_PREFIX + "window_frames": str(cfg.window_frames),
            METADATA_PREFIX + "frame_rate_hz": repr(float(cfg.frame_rate_hz)),
            METADATA_PREFIX + "model_config": json.dumps(self.model_config, sort_keys=True),
            METADATA_PREFIX + "training_data_hash": self.training_data_hash,
            METADATA_PREFIX + "graphsim_version": self.graphsim_version,
            METADATA_PREFIX + "inputs": json.dumps(
                {
                    "nodes": ["P", cfg.window_frames, "N", cfg.num_node_features],
                    "adjacency": ["P", cfg.window_frames, "N", "N"],
                    "node_mask": ["P", "N"],
                    "ped_dynamics": ["P", cfg.window_frames, DYNAMICS_DIM],
                    "ego_dynamics": ["P", cfg.window_frames, DYNAMICS_DIM],
                }
            ),
            METADATA_PREFIX + "outputs": json.dumps({OUTPUT_NAME: ["P"]}),
        }
        if self.calibration is not None:
            props[CALIBRATION_KEY] = json.dumps(self.calibration, sort_keys=True)
        return props

    @classmethod
    def from_props(cls, props: dict[str, str], source: str = "model") -> ModelMetadata:
        """Parse ``metadata_props``; refuses models without graphsim metadata.

        Raises:
            GraphsimInputError: Missing keys or malformed values, naming ``source`` and the key.
        """

        def get(key: str) -> str:
            full = METADATA_PREFIX + key
            if full not in props:
                raise GraphsimInputError(f"{source}: metadata key '{full}' is missing; not a graphsim model?")
            return props[full]

        try:
            preprocess = from_dict(PreprocessConfig, json.loads(get("preprocess_config")))
            return cls(
                model_id=get("model_id"),
                preprocess=preprocess,
                threshold=float(props.get(METADATA_PREFIX + "threshold", DEFAULT_THRESHOLD)),
                threshold_rule=props.get(METADATA_PREFIX + "threshold_rule", "fixed"),
                preprocess_version=int(get("preprocess_version")),
                model_config=json.loads(props.get(METADATA_PREFIX + "model_config", "{}")),
                training_data_hash=props.get(METADATA_PREFIX + "training_data_hash", ""),
                graphsim_version=props.get(METADATA_PREFIX + "graphsim_version", ""),
                calibration=json.loads(props[CALIBRATION_KEY]) if CALIBRATION_KEY in props else None,
            )
        except (ValueError, TypeError) as exc:
            raise GraphsimInputError(f"{source}: malformed graphsim metadata: {exc}") from exc
