"""Per-dataset action / proprio statistics: computed once, cached on disk, applied inside the tf.data graph.

The statistics of one dataset (SPEC §3: ``mean, std, max, min, q01, q99`` per dimension, the action ``mask``,
``num_transitions``, ``num_trajectories``) are computed over *all* of its episodes (every split, so train and val
runs agree), after standardization and the config's trajectory filters (exactly the transitions training sees).

They are cached as JSON under ``<cache_dir>/<dataset>--<key>.json``. The key hashes what the numbers depend on:

* the data: the source's fingerprint (RLDS: tfds name, version, per-split episode counts and byte sizes, and every
  data file's name and size; LeRobot: :func:`prismatic.vla.datasets.lerobot.statistics.data_fingerprint`);
* the transform: the source code of the standardization function and of the same-package functions it calls
  (two levels deep), and the dataset config;
* this module's ``STATISTICS_VERSION`` and the pipeline flags that filter transitions.

Change any of them and the key changes, so stale statistics are never used. Files are written atomically, so a
run killed mid-write (or two ranks writing at once) leaves either no file or a complete one.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import json
import logging
import os
import types
from pathlib import Path
from typing import Any, Callable, Mapping, Optional

import numpy as np

from prismatic.util.progress import progress_bar
from prismatic.util.jsonable import write_json_atomic
from prismatic.vla.datasets.statistics_file import default_action_mask
from prismatic.vla.normalization import NormalizationType
from prismatic.vla.datasets.pipeline.formats import EpisodeSource
from prismatic.vla.datasets.pipeline.schema import read_standardized_trajectories
from prismatic.vla.datasets.pipeline.tf_setup import graph_fn, tf

_log = logging.getLogger(__name__)

#: Bump when the way statistics are computed changes (invalidates every cache entry).
STATISTICS_VERSION = 1
_EPS = 1e-8


def default_cache_dir() -> Path:
    """``$PRISMATIC_STATS_CACHE`` if set, else ``~/.cache/prismatic/dataset_statistics``."""
    return Path(os.environ.get("PRISMATIC_STATS_CACHE", Path.home() / ".cache" / "prismatic" / "dataset_statistics"))


# --------------------------------------------------------------------------------------------------------------
# Cache key
# --------------------------------------------------------------------------------------------------------------


def _code_of(fn: Any, depth: int, seen: set[int]) -> list[str]:
    """Source of ``fn`` and of the same-package functions its code names (recursively, to ``depth``).

    Partials contribute their function and arguments, callable objects their class's source; nothing that
    varies between processes (such as an object's address) goes in.
    """
    if id(fn) in seen:
        return []
    seen.add(id(fn))
    if isinstance(fn, functools.partial):
        return _code_of(fn.func, depth, seen) + [repr(fn.args), repr(sorted(fn.keywords.items()))]
    fn = inspect.unwrap(fn)
    if isinstance(fn, types.MethodType):
        fn = fn.__func__
    target = fn if isinstance(fn, (types.FunctionType, type)) else type(fn)
    try:
        parts = [inspect.getsource(target)]
    except (OSError, TypeError):
        parts = [f"{getattr(target, '__module__', '?')}.{getattr(target, '__qualname__', '?')}"]
    code = getattr(fn, "__code__", None)
    if depth > 0 and code is not None:
        package = (getattr(fn, "__module__", "") or "").split(".")[0]
        names = set(code.co_names)
        for const in code.co_consts:  # nested functions / lambdas
            if isinstance(const, types.CodeType):
                names.update(const.co_names)
        for name in sorted(names):
            ref = getattr(fn, "__globals__", {}).get(name)
            if isinstance(ref, types.FunctionType) and (ref.__module__ or "").split(".")[0] == package:
                parts.extend(_code_of(ref, depth - 1, seen))
    return parts


def transform_fingerprint(transform: Optional[Callable[..., Any]]) -> str:
    """A hash of the transform's code (see the module docstring); ``"none"`` for no transform."""
    if transform is None:
        return "none"
    return hashlib.sha256("\n".join(_code_of(transform, 2, set())).encode()).hexdigest()


def statistics_cache_key(
    source: EpisodeSource,
    config: Mapping[str, Any],
    transform: Optional[Callable[..., Any]],
    skip_unlabeled: bool,
) -> str:
    """The cache key of one dataset's statistics (16 hex digits)."""
    payload = {
        "statistics_version": STATISTICS_VERSION,
        "data": source.fingerprint(),
        "transform": transform_fingerprint(transform),
        "config": config,
        "skip_unlabeled": bool(skip_unlabeled),
    }
    blob = json.dumps(payload, sort_keys=True, default=lambda o: int(o) if isinstance(o, (int, np.integer)) else str(o))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# --------------------------------------------------------------------------------------------------------------
# Computation
# --------------------------------------------------------------------------------------------------------------


def array_statistics(x: np.ndarray) -> dict[str, list[float]]:
    """Per-dimension ``mean, std, max, min, q01, q99`` of ``x`` ``[N, D]`` (numpy's defaults: population std,
    linear-interpolation quantiles)."""
    x = np.asarray(x, dtype=np.float64)
    if x.shape[1] == 0:
        return {k: [] for k in ("mean", "std", "max", "min", "q01", "q99")}
    return {
        "mean": x.mean(0).tolist(),
        "std": x.std(0).tolist(),
        "max": x.max(0).tolist(),
        "min": x.min(0).tolist(),
        "q01": np.quantile(x, 0.01, axis=0).tolist(),
        "q99": np.quantile(x, 0.99, axis=0).tolist(),
    }


def compute_statistics(
    trajectories: tf.data.Dataset,
    name: str,
    action_mask: Optional[list[bool]] = None,
    action_encoding: Optional[int] = None,
    total: Optional[int] = None,
) -> dict[str, Any]:
    """Statistics of trajectories in the common schema (one pass, with a progress bar)."""
    actions, proprios = [], []
    ds = trajectories.map(graph_fn(lambda t: {"action": t["action"], "proprio": t["observation"]["proprio"]}))
    for traj in progress_bar(ds.as_numpy_iterator(), total=total, desc=f"statistics of {name}", unit="episode",
                             leave=False):
        actions.append(traj["action"])
        proprios.append(traj["proprio"])
    if not actions:
        raise ValueError(
            f"dataset {name!r} has no usable trajectories (all empty, filtered out, or without a language instruction)"
        )
    action = np.concatenate(actions, 0)
    proprio = np.concatenate(proprios, 0)
    mask = list(action_mask) if action_mask is not None else default_action_mask(action.shape[1], action_encoding)
    if len(mask) != action.shape[1]:
        raise ValueError(
            f"dataset {name!r}: action_normalization_mask has {len(mask)} entries, actions have {action.shape[1]} dims"
        )
    return {
        "action": {**array_statistics(action), "mask": [bool(m) for m in mask]},
        "proprio": array_statistics(proprio),
        "num_transitions": int(action.shape[0]),
        "num_trajectories": len(actions),
    }


def get_dataset_statistics(
    source: EpisodeSource,
    name: str,
    config: Mapping[str, Any],
    transform: Optional[Callable[..., Any]],
    *,
    skip_unlabeled: bool = True,
    cache_dir: Optional[str | os.PathLike] = None,
    num_parallel_reads: int = 1,
    num_parallel_calls: int = 1,
) -> dict[str, Any]:
    """The cached statistics of one dataset (any format), computing (and caching) them on a miss."""
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    key = statistics_cache_key(source, config, transform, skip_unlabeled)
    path = cache_dir / f"{name}--{key}.json"
    if path.is_file():
        try:
            with open(path) as f:
                cached = json.load(f)
            cached.pop("cache_key", None)
            return cached
        except (OSError, json.JSONDecodeError) as e:  # unreadable: recompute
            _log.warning("ignoring unreadable statistics cache %s: %s", path, e)
    stats = source.stored_statistics(name, config, transform)
    if stats is None:
        everything = source.all_episodes()
        ds = read_standardized_trajectories(
            source, everything, name, config, transform, shuffle=False, seed=0, skip_unlabeled=skip_unlabeled,
            num_parallel_reads=num_parallel_reads, num_parallel_calls=num_parallel_calls, decode_images=False,
        )
        stats = compute_statistics(ds, name, config.get("action_normalization_mask"), config.get("action_encoding"),
                                   total=source.num_episodes(everything))
    write_json_atomic(path, {**stats, "cache_key": key})  # the key inside too, for a human reading the cache
    _log.info("wrote statistics of %s to %s", name, path)
    return stats


# --------------------------------------------------------------------------------------------------------------
# Normalization in the graph (numpy twins in prismatic.vla.normalization)
# --------------------------------------------------------------------------------------------------------------


def normalize_tf(
    x: tf.Tensor, stats: Mapping[str, Any], norm_type: NormalizationType | str, mask: Optional[list[bool]] = None
) -> tf.Tensor:
    """Graph version of :func:`prismatic.vla.normalization.normalize` (float32 ``[..., D]``; masked dims only)."""
    norm_type = NormalizationType(norm_type)
    dim = len(stats["mean"])
    if dim == 0:
        return x
    if mask is None:
        mask = stats.get("mask")
    m = tf.constant(np.asarray(mask if mask is not None else [True] * dim, bool))
    c = lambda k: tf.constant(np.asarray(stats[k], np.float32))  # noqa: E731
    if norm_type is NormalizationType.NORMAL:
        out = (x - c("mean")) / (c("std") + _EPS)
    else:
        lo, hi = (c("q01"), c("q99")) if norm_type is NormalizationType.BOUNDS_Q99 else (c("min"), c("max"))
        out = tf.clip_by_value(2.0 * (x - lo) / (hi - lo + _EPS) - 1.0, -1.0, 1.0)
        constant = tf.constant(np.asarray(stats["min"]) == np.asarray(stats["max"]))
        out = tf.where(constant, tf.zeros_like(out), out)
    return tf.where(m, out, x)


def normalize_trajectory(
    traj: dict[str, Any], stats: Mapping[str, Any], norm_type: NormalizationType | str, normalize_proprio: bool = True
) -> dict[str, Any]:
    """Normalize ``action`` (with the statistics' mask) and, optionally, ``observation.proprio`` (all dims)."""
    out = dict(traj)
    out["action"] = normalize_tf(traj["action"], stats["action"], norm_type)
    if normalize_proprio and "proprio" in stats:
        obs = dict(traj["observation"])
        proprio_stats = {k: v for k, v in stats["proprio"].items() if k != "mask"}
        obs["proprio"] = normalize_tf(obs["proprio"], proprio_stats, norm_type)
        out["observation"] = obs
    return out
