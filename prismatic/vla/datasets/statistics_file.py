"""The ``dataset_statistics.json`` file (SPEC §3), without TensorFlow: writing it (atomically, through
:func:`prismatic.util.jsonable.write_json_atomic`), loading, merging per dataset, selecting a dataset's entry, and
the default action normalization mask the pipeline writes into it.

The normalization formulas that read these statistics are :mod:`prismatic.vla.normalization` (shared with the
model's ``predict_action``); the tf.data pipeline applies the same formulas in the graph
(:func:`prismatic.vla.datasets.pipeline.statistics.normalize_tf`, tested against them). A missing ``mask`` means all
True; the mask the pipeline *writes* is :func:`default_action_mask` unless a dataset config sets
``action_normalization_mask``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from prismatic.util.jsonable import to_jsonable, write_json_atomic
from prismatic.vla.normalization import resolve_unnorm_key

STATISTICS_FILENAME = "dataset_statistics.json"

__all__ = [
    "STATISTICS_FILENAME",
    "default_action_mask",
    "load_dataset_statistics",
    "save_dataset_statistics",
    "select_statistics",
    "write_json_atomic",
]


def default_action_mask(action_dim: int, action_encoding: int | None = None) -> list[bool]:
    """The normalization mask used when a dataset config has no ``action_normalization_mask``.

    Every dimension is normalized except the last one, which all registered encodings use for the gripper
    (``EEF_POS``: ``[True] * 6 + [False]``; ``EEF_POS_GRIPPER``, e.g. Meta-World: ``[True] * 3 + [False]``). A
    dataset without a gripper dimension sets ``action_normalization_mask`` in its config. ``action_encoding`` is
    accepted so that a future encoding with another layout can be special-cased here.
    """
    del action_encoding  # all current encodings end with the gripper
    if action_dim <= 0:
        raise ValueError(f"action_dim must be positive, got {action_dim}")
    if action_dim == 1:
        return [True]
    return [True] * (action_dim - 1) + [False]


# --------------------------------------------------------------------------------------------------------------
# dataset_statistics.json
# --------------------------------------------------------------------------------------------------------------


def select_statistics(norm_stats: Mapping[str, Any], unnorm_key: str | None = None) -> dict[str, Any]:
    """One dataset's statistics; ``unnorm_key=None`` is allowed only when there is exactly one (SPEC §3)."""
    return dict(norm_stats[resolve_unnorm_key(norm_stats, unnorm_key)])


def load_dataset_statistics(path: str | os.PathLike) -> dict[str, Any]:
    """Read a ``dataset_statistics.json`` (a file, or a folder holding one)."""
    path = Path(path)
    if path.is_dir():
        path = path / STATISTICS_FILENAME
    if not path.is_file():
        raise FileNotFoundError(f"no dataset statistics at {path}")
    with open(path) as f:
        return json.load(f)


def save_dataset_statistics(
    dataset_statistics: Mapping[str, Mapping[str, Any]], out_dir: str | os.PathLike, merge: bool = True
) -> Path:
    """Write ``out_dir/dataset_statistics.json`` in SPEC §3's format.

    With ``merge`` an existing file's entries are kept and entries of the same dataset are replaced by the new ones
    (a fine-tuning run dir then still holds the statistics of the data it started from). Only the SPEC keys are
    written (``action``, ``proprio``, ``num_transitions``, ``num_trajectories``), so internal fields never leak.
    """
    path = Path(out_dir) / STATISTICS_FILENAME
    merged: dict[str, Any] = {}
    if merge and path.is_file():
        merged.update(load_dataset_statistics(path))
    for name, stats in dataset_statistics.items():
        entry: dict[str, Any] = {}
        for key in ("action", "proprio"):
            if key in stats:
                fields = ("mean", "std", "max", "min", "q01", "q99") + (("mask",) if key == "action" else ())
                entry[key] = {f: to_jsonable(stats[key][f]) for f in fields if f in stats[key]}
        entry["num_transitions"] = int(stats["num_transitions"])
        entry["num_trajectories"] = int(stats["num_trajectories"])
        merged[name] = entry
    return write_json_atomic(path, merged)
