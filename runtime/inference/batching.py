"""Several frames' model inputs in one onnxruntime run (the stream's cross-vehicle batch).

Targets are padded to the largest node count among the frames, the same padding a frame's own
targets get (zero features, identity adjacency on the padded diagonal, mask 0), so each target's
probability is what its own frame's run gives, to float rounding.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.preprocessing.inputs import GraphInputs


def concat_inputs(parts: Sequence[GraphInputs]) -> GraphInputs:
    """The targets of ``parts`` (same T and Q) as one input, padded to the largest N.

    Returns:
        P = sum of the parts' P targets, in order; no node names (``node_columns`` is ``None``).
    """
    n = max(p.nodes.shape[2] for p in parts)
    total = sum(p.num_targets for p in parts)
    _, t, _, q = parts[0].nodes.shape
    nodes = np.zeros((total, t, n, q), dtype=np.float32)
    adjacency = np.zeros((total, t, n, n), dtype=np.float32)
    adjacency[..., np.arange(n), np.arange(n)] = 1.0
    node_mask = np.zeros((total, n), dtype=np.float32)
    row = 0
    for p in parts:
        k, m = p.num_targets, p.nodes.shape[2]
        nodes[row : row + k, :, :m] = p.nodes
        adjacency[row : row + k, :, :m, :m] = p.adjacency
        node_mask[row : row + k, :m] = p.node_mask
        row += k
    return GraphInputs(
        target_track_ids=tuple(tid for p in parts for tid in p.target_track_ids),
        nodes=nodes,
        adjacency=adjacency,
        node_mask=node_mask,
        ped_dynamics=np.concatenate([p.ped_dynamics for p in parts]),
        ego_dynamics=np.concatenate([p.ego_dynamics for p in parts]),
    )


def predict_together(predictor: Predictor, parts: Sequence[GraphInputs | None]) -> list[np.ndarray]:
    """Probabilities of every part's targets from one session run.

    Args:
        predictor: The model.
        parts: Per frame its inputs, ``None`` for a frame without targets.

    Returns:
        Per part a (P_i,) float32 array (empty for ``None``).
    """
    present = [p for p in parts if p is not None and p.num_targets > 0]
    if len(present) <= 1:
        return [np.zeros(0, dtype=np.float32) if p is None else predictor.predict(p) for p in parts]
    probs = predictor.predict(concat_inputs(present))
    out, row = [], 0
    for p in parts:
        k = 0 if p is None else p.num_targets
        out.append(probs[row : row + k])
        row += k
    return out
