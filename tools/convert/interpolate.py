"""PePScenes' 2 Hz -> 10 Hz upsampling: linear translation and size, quaternion slerp rotation.

Time is the interpolation parameter (keyframes are not exactly 0.5 s apart), so a box moving
at constant velocity is reproduced exactly and a rotation at constant rate is reproduced by
slerp. Works for object boxes along their prev/next chains and for the ego pose alike.
"""

from __future__ import annotations

import itertools

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.tools.convert import quaternions


def upsample_timestamps(keyframe_ns: np.ndarray, factor: int) -> np.ndarray:
    """Frame times with ``factor - 1`` evenly spaced frames inserted between keyframes.

    Args:
        keyframe_ns: (S,) int64 strictly increasing keyframe times, ns.
        factor: Frames per keyframe interval (5: 2 Hz -> 10 Hz).

    Returns:
        (factor * (S - 1) + 1,) int64; keyframe k is frame ``factor * k``.
    """
    if factor < 1:
        raise GraphsimInputError(f"upsampling factor must be >= 1, got {factor}")
    keyframe_ns = np.asarray(keyframe_ns, dtype=np.int64)
    if keyframe_ns.size == 0:
        return keyframe_ns
    if (np.diff(keyframe_ns) <= 0).any():
        raise GraphsimInputError("keyframe timestamps are not strictly increasing")
    start = keyframe_ns[:-1, None]
    span = np.diff(keyframe_ns)[:, None]
    inner = start + (span * np.arange(factor)[None, :]) // factor
    return np.concatenate([inner.reshape(-1), keyframe_ns[-1:]])


def track_frames(sample_index: np.ndarray, factor: int, max_gap_samples: int) -> np.ndarray:
    """The frames an annotated object occupies after upsampling.

    An object is interpolated between two consecutive annotations of its prev/next chain when
    they are at most ``max_gap_samples`` keyframes apart; across a longer gap it is absent
    from the frames in between (present again at the next annotation).

    Args:
        sample_index: (A,) strictly increasing keyframe indices of the object's annotations.
        factor: Frames per keyframe interval.
        max_gap_samples: Largest keyframe distance that is bridged by interpolation (>= 1).

    Returns:
        (Q,) int64 strictly increasing frame indices.
    """
    sample_index = np.asarray(sample_index, dtype=np.int64)
    if max_gap_samples < 1:
        raise GraphsimInputError(f"max_gap_samples must be >= 1, got {max_gap_samples}")
    parts = [factor * sample_index]
    for a, b in itertools.pairwise(sample_index):
        if b - a <= max_gap_samples:
            parts.append(np.arange(factor * a + 1, factor * b))
    return np.unique(np.concatenate(parts))


def _brackets(key_ns: np.ndarray, query_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left keyframe index and fraction of each query time (clamped to the key range)."""
    if key_ns.size == 1:
        return np.zeros(query_ns.shape, dtype=np.int64), np.zeros(query_ns.shape)
    left = np.clip(np.searchsorted(key_ns, query_ns, side="right") - 1, 0, key_ns.size - 2)
    span = (key_ns[left + 1] - key_ns[left]).astype(np.float64)
    alpha = np.clip((query_ns - key_ns[left]).astype(np.float64) / span, 0.0, 1.0)
    return left, alpha


def lerp_at(key_ns: np.ndarray, values: np.ndarray, query_ns: np.ndarray) -> np.ndarray:
    """Linear interpolation in time (held constant outside the key range).

    Args:
        key_ns: (A,) int64 strictly increasing key times, ns.
        values: (A, D) values at the keys.
        query_ns: (Q,) int64 query times, ns.

    Returns:
        (Q, D) float64.
    """
    left, alpha = _brackets(np.asarray(key_ns), np.asarray(query_ns))
    values = np.asarray(values, dtype=np.float64)
    if values.shape[0] == 1:
        return np.repeat(values, len(query_ns), axis=0)
    return values[left] + alpha[:, None] * (values[left + 1] - values[left])


def slerp_at(key_ns: np.ndarray, quats: np.ndarray, query_ns: np.ndarray) -> np.ndarray:
    """Quaternion slerp in time (held constant outside the key range).

    Args:
        key_ns: (A,) int64 strictly increasing key times, ns.
        quats: (A, 4) unit quaternions [w, x, y, z].
        query_ns: (Q,) int64 query times, ns.

    Returns:
        (Q, 4) unit quaternions.
    """
    left, alpha = _brackets(np.asarray(key_ns), np.asarray(query_ns))
    quats = quaternions.normalize(quats)
    if quats.shape[0] == 1:
        return np.repeat(quats, len(query_ns), axis=0)
    return quaternions.slerp(quats[left], quats[left + 1], alpha)
