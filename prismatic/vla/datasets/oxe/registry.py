"""The registry of RLDS datasets and mixtures the pipeline can read.

Every dataset the pipeline reads has two entries: a *config* (which observation keys are the primary / secondary /
wrist camera and the proprioceptive state, and how actions are encoded) and a *standardization transform* (a
function from one raw trajectory to the common schema with 7-D, or N-D, actions). The OXE datasets of the paper
are registered when ``prismatic.vla.datasets.oxe`` is imported; users add their own with
:func:`register_dataset` from any module, then name that module with :func:`import_dataset_module` (or the
trainer's ``--data.dataset_modules``), without editing this package.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from enum import IntEnum
from pathlib import Path
from typing import Any, Callable

Trajectory = dict[str, Any]
StandardizationTransform = Callable[[Trajectory], Trajectory]


class StateEncoding(IntEnum):
    """How the proprioceptive state vector is laid out."""

    NONE = -1
    POS_EULER = 1  # EEF XYZ (3) + roll-pitch-yaw (3) + <pad> (1) + gripper (1)
    POS_QUAT = 2  # EEF XYZ (3) + quaternion (4) + gripper (1)
    JOINT = 3  # joint angles (7, padded) + gripper (1)
    JOINT_BIMANUAL = 4


class ActionEncoding(IntEnum):
    """How the standardized action vector is laid out."""

    EEF_POS = 1  # EEF delta XYZ (3) + roll-pitch-yaw delta (3) + gripper open/close (1); mask [True]*6 + [False]
    JOINT_POS = 2
    JOINT_POS_BIMANUAL = 3
    EEF_R6 = 4
    EEF_POS_GRIPPER = 5  # EEF delta XYZ (3) + gripper (1), e.g. Meta-World; mask [True]*3 + [False]


#: name -> {"image_obs_keys": {"primary"|"secondary"|"wrist": key | None}, "depth_obs_keys": {...},
#:          "state_obs_keys": [key | None, ...], "state_encoding": StateEncoding, "action_encoding": ActionEncoding}
OXE_DATASET_CONFIGS: dict[str, dict[str, Any]] = {}
#: name -> function(raw trajectory) -> standardized trajectory
OXE_STANDARDIZATION_TRANSFORMS: dict[str, StandardizationTransform] = {}
#: mixture name -> [(dataset name, weight), ...]
OXE_NAMED_MIXTURES: dict[str, list[tuple[str, float]]] = {}

_REQUIRED_CONFIG_KEYS = ("image_obs_keys", "state_obs_keys", "state_encoding", "action_encoding")


def register_dataset(
    name: str, config: dict[str, Any], transform: StandardizationTransform, *, overwrite: bool = False
) -> None:
    """Add a dataset to the registry. ``config`` follows :data:`OXE_DATASET_CONFIGS`; raises on a bad config."""
    missing = [k for k in _REQUIRED_CONFIG_KEYS if k not in config]
    if missing:
        raise ValueError(f"dataset config for {name!r} lacks {missing}; required keys are {list(_REQUIRED_CONFIG_KEYS)}")
    unknown_cams = set(config["image_obs_keys"]) - {"primary", "secondary", "wrist"}
    if unknown_cams:
        raise ValueError(f"dataset {name!r}: image_obs_keys has unknown cameras {sorted(unknown_cams)}; use primary/secondary/wrist")
    if not callable(transform):
        raise TypeError(f"the standardization transform for {name!r} must be callable, got {type(transform).__name__}")
    if not overwrite and name in OXE_DATASET_CONFIGS:
        raise ValueError(f"dataset {name!r} is already registered; pass overwrite=True to replace it")
    cfg = {"depth_obs_keys": {"primary": None, "secondary": None, "wrist": None}, **config}
    cfg["image_obs_keys"] = {"primary": None, "secondary": None, "wrist": None, **config["image_obs_keys"]}
    OXE_DATASET_CONFIGS[name] = cfg
    OXE_STANDARDIZATION_TRANSFORMS[name] = transform


def register_mixture(name: str, datasets: list[tuple[str, float]], *, overwrite: bool = False) -> None:
    """Add a named mixture of ``(dataset, weight)`` pairs."""
    if not overwrite and name in OXE_NAMED_MIXTURES:
        raise ValueError(f"mixture {name!r} is already registered; pass overwrite=True to replace it")
    if not datasets or any(w < 0 for _, w in datasets):
        raise ValueError(f"mixture {name!r} needs at least one dataset and non-negative weights, got {datasets}")
    OXE_NAMED_MIXTURES[name] = [(str(d), float(w)) for d, w in datasets]


def get_mixture(name: str) -> list[tuple[str, float]]:
    """The ``(dataset, weight)`` list of a named mixture, or a dataset name alone (weight 1)."""
    if name in OXE_NAMED_MIXTURES:
        return list(OXE_NAMED_MIXTURES[name])
    if name in OXE_DATASET_CONFIGS:
        return [(name, 1.0)]
    raise ValueError(
        f"unknown data mixture {name!r}. Known mixtures: {sorted(OXE_NAMED_MIXTURES)}; "
        f"a single registered dataset name also works: {sorted(OXE_DATASET_CONFIGS)}"
    )


def get_dataset_config(name: str) -> dict[str, Any]:
    if name not in OXE_DATASET_CONFIGS:
        raise ValueError(
            f"dataset {name!r} is not registered. Register it with "
            f"prismatic.vla.datasets.oxe.register_dataset(...) in a module named by --data.dataset_modules. "
            f"Registered: {sorted(OXE_DATASET_CONFIGS)}"
        )
    return OXE_DATASET_CONFIGS[name]


def import_dataset_module(spec: str) -> None:
    """Import a user module (dotted name or path to a ``.py`` file) whose import calls :func:`register_dataset`."""
    path = Path(spec)
    if spec.endswith(".py"):
        if not path.is_file():
            raise FileNotFoundError(f"dataset module file {spec!r} does not exist")
        mod_name = f"_prismatic_user_datasets_{path.stem}"
        module_spec = importlib.util.spec_from_file_location(mod_name, path)
        assert module_spec is not None and module_spec.loader is not None
        module = importlib.util.module_from_spec(module_spec)
        sys.modules[mod_name] = module
        module_spec.loader.exec_module(module)
    else:
        importlib.import_module(spec)
