"""What the pipeline's statistics (:mod:`prismatic.vla.datasets.pipeline.statistics`) need of a LeRobot dataset.

Our statistics (SPEC §3, q01 / q99 with numpy) are computed by the pipeline over every episode after the
standardization transform and the config's filters (no frame is decoded for it) and cached like RLDS ones; the
cache key hashes :func:`data_fingerprint` (``codebase_version``, ``meta/info.json``'s bytes, the names and sizes of
every file under ``meta/`` and ``data/``) with the transform's code and the config.

``meta/stats.json`` is lerobot's: its quantiles (when it has any) come from histograms and it describes the
features before our transform and filters, so it is never used unless the config asks for it with
``"use_meta_stats": True`` -- allowed only for a dataset read as stored (no transform, no filters), and then
copied into our cache as the authoritative entry, which saves the pass over the data.
"""

from __future__ import annotations

import hashlib
import json
from typing import TYPE_CHECKING, Any, Callable, Mapping, Optional

import numpy as np

from prismatic.vla.datasets.lerobot.config import identity_transform
from prismatic.vla.datasets.lerobot.meta import LeRobotFormatError
from prismatic.vla.datasets.statistics_file import default_action_mask

if TYPE_CHECKING:
    from prismatic.vla.datasets.lerobot.reader import LeRobotSource


def data_fingerprint(source: LeRobotSource) -> dict[str, Any]:
    """What identifies the data on disk (see the module docstring); videos do not change the statistics."""
    root = source.root
    files = []
    for sub in ("meta", "data"):
        for path in sorted((root / sub).rglob("*")):
            if path.is_file():
                files.append([path.relative_to(root).as_posix(), path.stat().st_size])
    info = (root / "meta/info.json").read_bytes()
    return {"format": "lerobot", "version": source.meta.version, "info_sha256": hashlib.sha256(info).hexdigest(),
            "files": files}


def meta_statistics(source: LeRobotSource, config: Mapping[str, Any]) -> dict[str, Any]:
    """SPEC §3 statistics from ``meta/stats.json`` (action = the config's action_keys, proprio = its state keys)."""
    path = source.root / "meta/stats.json"
    if not path.is_file():
        raise LeRobotFormatError(f"{path} is missing; drop use_meta_stats from the dataset config to compute them")
    with open(path) as f:
        stats = json.load(f)

    def part(keys: list[str]) -> dict[str, list[float]]:
        out: dict[str, list[float]] = {k: [] for k in ("mean", "std", "max", "min", "q01", "q99")}
        for key in keys:
            if key not in stats:
                raise LeRobotFormatError(f"{path} has no statistics of {key!r}; drop use_meta_stats")
            missing = [s for s in out if s not in stats[key]]
            if missing:
                raise LeRobotFormatError(f"{path}: {key!r} lacks {missing} (datasets converted from v2.1 have no "
                                         "quantiles); drop use_meta_stats from the dataset config to compute them")
            for s in out:
                out[s].extend(float(v) for v in np.ravel(stats[key][s]))
        return out

    action = part(source.action_keys)
    mask = config.get("action_normalization_mask")
    mask = list(mask) if mask is not None else default_action_mask(len(action["q01"]), config.get("action_encoding"))
    count = stats[source.action_keys[0]].get("count", [source.meta.num_frames])
    return {
        "action": {**action, "mask": [bool(m) for m in mask]},
        "proprio": part([k for k in config.get("state_obs_keys") or [] if k is not None]),
        "num_transitions": int(np.ravel(count)[0]),
        "num_trajectories": len(source.meta.episodes),
    }


def stored_statistics(source: LeRobotSource, name: str, config: Mapping[str, Any],
                      transform: Optional[Callable[..., Any]]) -> Optional[dict[str, Any]]:
    """``meta/stats.json`` as our statistics when the config says ``use_meta_stats`` (and the dataset is read as
    stored), else None: the pipeline computes them."""
    if not config.get("use_meta_stats"):
        return None
    if transform not in (None, identity_transform) or config.get("drop_first_transition") or config.get("filter_noops"):
        raise ValueError(f"dataset {name!r}: use_meta_stats needs a dataset read as stored (no standardization "
                         "transform, no drop_first_transition / filter_noops); drop it to compute statistics")
    return meta_statistics(source, config)
