"""Action / proprio normalization with dataset statistics (SPEC §3), in numpy: used at inference, where
TensorFlow is not imported. The tf.data pipeline applies the same formulas in TensorFlow.
"""

from __future__ import annotations

from enum import Enum
from typing import Any, Mapping

import numpy as np

EPS = 1e-8


class NormalizationType(str, Enum):
    NORMAL = "normal"  # (x - mean) / std
    BOUNDS = "bounds"  # min / max -> [-1, 1]
    BOUNDS_Q99 = "bounds_q99"  # 1st / 99th percentile -> [-1, 1], clipped (OpenVLA's default)


def resolve_unnorm_key(norm_stats: Mapping[str, Any], unnorm_key: str | None) -> str:
    """The statistics key to use: ``unnorm_key`` itself, or the only key when there is exactly one."""
    keys = sorted(norm_stats)
    if unnorm_key is None:
        if len(keys) == 1:
            return keys[0]
        raise ValueError(
            f"this model was trained on {len(keys)} datasets, so pass unnorm_key=...; valid keys: {keys}"
        )
    if unnorm_key not in norm_stats:
        raise ValueError(f"unknown unnorm_key {unnorm_key!r}; valid keys: {keys}")
    return unnorm_key


def _mask(stats: Mapping[str, Any], dim: int) -> np.ndarray:
    mask = stats.get("mask")
    return np.ones(dim, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)


def normalize(x: np.ndarray, stats: Mapping[str, Any], kind: NormalizationType = NormalizationType.BOUNDS_Q99) -> np.ndarray:
    """Map raw values to the model's range where ``mask`` is True; dims with min == max become 0."""
    x = np.asarray(x, dtype=np.float64)
    mask = _mask(stats, x.shape[-1])
    if kind == NormalizationType.NORMAL:
        mean, std = np.asarray(stats["mean"]), np.asarray(stats["std"])
        out = (x - mean) / (std + EPS)
    else:
        lo_key, hi_key = ("q01", "q99") if kind == NormalizationType.BOUNDS_Q99 else ("min", "max")
        lo, hi = np.asarray(stats[lo_key]), np.asarray(stats[hi_key])
        out = np.clip(2.0 * (x - lo) / (hi - lo + EPS) - 1.0, -1.0, 1.0)
        if "min" in stats and "max" in stats:
            out = np.where(np.asarray(stats["min"]) == np.asarray(stats["max"]), 0.0, out)
    return np.where(mask, out, x)


def unnormalize_actions(
    normalized: np.ndarray, stats: Mapping[str, Any], kind: NormalizationType = NormalizationType.BOUNDS_Q99
) -> np.ndarray:
    """Inverse of :func:`normalize` where ``mask`` is True; other dims pass through (e.g. the gripper)."""
    normalized = np.asarray(normalized, dtype=np.float64)
    mask = _mask(stats, normalized.shape[-1])
    if kind == NormalizationType.NORMAL:
        out = normalized * (np.asarray(stats["std"]) + EPS) + np.asarray(stats["mean"])
    else:
        lo_key, hi_key = ("q01", "q99") if kind == NormalizationType.BOUNDS_Q99 else ("min", "max")
        lo, hi = np.asarray(stats[lo_key]), np.asarray(stats[hi_key])
        out = 0.5 * (normalized + 1.0) * (hi - lo) + lo
    return np.where(mask, out, normalized)


def normalize_proprio(proprio: Any, dataset_stats: Mapping[str, Any], name: str, dim: int, batch: int
                      ) -> np.ndarray | None:
    """A model input's raw robot state ``(P,)`` / ``(B, P)`` normalized with the dataset's ``proprio`` statistics
    (every dimension, as the data pipeline does), ``[B, P]``; ``None`` for a model without a state input (``dim``
    0). Raises a ``ValueError`` that says what was expected for a missing, superfluous or misshapen state."""
    if not dim:
        if proprio is not None:
            raise ValueError("this model takes no proprio input (its config has proprio_dim=0); drop proprio")
        return None
    if proprio is None:
        raise ValueError(f"this model needs proprio: the robot state, {dim} values per observation")
    if hasattr(proprio, "detach"):  # a torch tensor
        proprio = proprio.detach().cpu().numpy()
    state = np.asarray(proprio, np.float64)
    state = state.reshape(1, -1) if state.ndim == 1 else state
    if state.shape != (batch, dim):
        raise ValueError(f"proprio must have shape ({dim},) or ({batch}, {dim}) for {batch} prompt(s), "
                         f"got {tuple(np.shape(proprio))}")
    stats = dataset_stats.get("proprio")
    if stats is None or len(stats.get("q01", ())) != dim:
        raise ValueError(f"the statistics of {name!r} have no {dim}-D proprio entry; this model needs them to "
                         f"normalize the state (train with the dataset's proprio)")
    return normalize(state, {k: v for k, v in stats.items() if k != "mask"})
