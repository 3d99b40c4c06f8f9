"""The Meta-World demonstrations as an RLDS dataset: feature spec, writer, and its registration with the pipeline.

Importing this module registers dataset ``metaworld_mt`` (train with ``--data.dataset_modules
prismatic.eval.metaworld.dataset``). Raw RLDS layout, one step per executed action (written by
``scripts/collect_metaworld.py``)::

    observation/image       uint8 [128, 128, 3] (PNG; upright frame before the action, ``close`` camera)
    observation/wrist_image uint8 [128, 128, 3] (PNG; the same instant from the wrist camera, ``gripperPOV``)
    observation/state       float32 [4]  hand xyz (m), gripper opening in [0, 1] (Meta-World's state[:4])
    action                  float32 [4]  the expert's Meta-World action: xyz delta, gripper effort, +1 = close
                                         (what was executed, unless collected with --action-noise)
    language_instruction    text         e.g. "open the drawer"
    reward, discount        float32;  is_first, is_last, is_terminal  bool (last step = success = terminal)
    episode_metadata        task (text), goal_index, mt1_seed (int32)

The standardization transform maps the gripper effort ``e`` to OpenVLA's absolute convention ``(1 - e) / 2``
(1 = open, 0 = closed); evaluation maps policy outputs back with :func:`to_env_action` (``1 - 2 g``). Actions are
4-D (``ActionEncoding.EEF_POS_GRIPPER``): xyz are normalized, the gripper is not (mask ``[T, T, T, F]``).

The pipeline reads ``image`` as camera ``primary``, ``wrist_image`` as camera ``wrist`` (``image_wrist``) and
``state`` as the 4-D ``proprio`` (normalized with the dataset statistics), so a model trained with
``--vla.camera_views '[primary, wrist]' --vla.proprio_dim 4`` sees all three.

Versions: 1.0.0 had no wrist frames; 1.1.0 adds ``observation/wrist_image`` (the episodes, primary frames and
actions are otherwise the same for the same seed: rendering a second camera does not change the simulation).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import tensorflow_datasets as tfds

from prismatic.eval.metaworld.env import from_env_action, to_env_action
from prismatic.vla.datasets.oxe.registry import ActionEncoding, StateEncoding, Trajectory, register_dataset
from prismatic.vla.datasets.pipeline.tf_setup import tf
from prismatic.vla.datasets.rlds.writer import write_rlds_dataset

__all__ = ["DATASET_NAME", "DATASET_CONFIG", "from_env_action", "metaworld_transform", "step_features",
           "to_env_action", "write_dataset"]

DATASET_NAME = "metaworld_mt"
DATASET_VERSION = "1.1.0"  # 1.1.0: observation/wrist_image

DATASET_CONFIG: dict[str, Any] = {
    "image_obs_keys": {"primary": "image", "secondary": None, "wrist": "wrist_image"},
    "state_obs_keys": ["state"],
    # The 4-D state (hand xyz, gripper opening) matches no OXE state layout; it is read and normalized as is.
    "state_encoding": StateEncoding.NONE,
    "action_encoding": ActionEncoding.EEF_POS_GRIPPER,
    "action_normalization_mask": [True, True, True, False],
}

EPISODE_METADATA_FEATURES: dict[str, Any] = {"task": tfds.features.Text(), "goal_index": np.int32, "mt1_seed": np.int32}


def step_features(size: int = 128) -> dict[str, Any]:
    """The tfds feature spec of one step (see the module docstring)."""
    return {
        "observation": {
            "image": tfds.features.Image(shape=(size, size, 3), encoding_format="png"),
            "wrist_image": tfds.features.Image(shape=(size, size, 3), encoding_format="png"),
            "state": tfds.features.Tensor(shape=(4,), dtype=np.float32),
        },
        "action": tfds.features.Tensor(shape=(4,), dtype=np.float32),
        "language_instruction": tfds.features.Text(),
        "reward": np.float32,
        "discount": np.float32,
        "is_first": np.bool_,
        "is_last": np.bool_,
        "is_terminal": np.bool_,
    }


def write_dataset(
    episodes: Iterable[dict[str, Any]], data_dir: str | os.PathLike, *, size: int = 128, overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Write episodes (as :func:`~prismatic.eval.metaworld.experts.expert_episodes` yields them) as
    ``data_dir/metaworld_mt/<DATASET_VERSION>``; returns that folder. ``progress``: the writer's bar of episodes written."""
    return write_rlds_dataset(
        episodes,
        data_dir,
        DATASET_NAME,
        step_features=step_features(size),
        episode_metadata_features=EPISODE_METADATA_FEATURES,
        version=DATASET_VERSION,
        description="Meta-World MT1 scripted-expert demonstrations (successful episodes, training goals).",
        overwrite=overwrite,
        progress=progress,
    )


def metaworld_transform(traj: Trajectory) -> Trajectory:
    """Raw trajectory -> common schema: float32 ``[T, 4]`` action with the gripper as ``(1 - effort) / 2``."""
    action = tf.cast(traj["action"], tf.float32)
    gripper = (1.0 - action[:, 3:4]) / 2.0
    traj["action"] = tf.concat([action[:, :3], gripper], axis=-1)
    return traj


register_dataset(DATASET_NAME, DATASET_CONFIG, metaworld_transform, overwrite=True)
