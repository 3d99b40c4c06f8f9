"""The scripted LIBERO-Object demonstrations as an RLDS dataset in the layout of the release's LIBERO data.

Importing this module registers dataset ``libero_object_scripted`` (train with ``--data.dataset_modules
prismatic.eval.libero.dataset``) with the config and transform of the release's ``libero_object_no_noops``, since the
layout is the same (written by :mod:`prismatic.eval.libero.collect`)::

    observation/image        uint8 [S, S, 3] JPEG  third-person camera (agentview), rotated 180 degrees
    observation/wrist_image  uint8 [S, S, 3] JPEG  wrist camera (robot0_eye_in_hand), rotated 180 degrees
    observation/state        float32 [8]  end-effector position (3), axis-angle (3), gripper finger positions (2)
    observation/joint_state  float32 [7]  arm joint positions
    action                   float32 [7]  LIBERO's OSC_POSE delta (6) and gripper (-1 = open, +1 = close): the
                                          expert's command (what it would execute without --action-noise)
    language_instruction     text         the task's instruction
    reward, discount; is_first, is_last, is_terminal (last step = success)
    episode_metadata         task_index, placement_seed, noops_dropped (int32); instruction (text)

Frames are stored exactly as the LIBERO harness hands them to a policy before its resize
(:func:`~prismatic.eval.libero.preprocess.prepare_frame`): rotated by 180 degrees and JPEG-encoded by the same
TensorFlow encoder with the same settings, so after the pipeline's resize (the same function the harness calls)
a training frame and the evaluation frame of the same simulator state are identical arrays (tested). As in the
release's regenerated data, no-op steps are not stored.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import tensorflow_datasets as tfds

from prismatic.vla.datasets.oxe import OXE_DATASET_CONFIGS, OXE_STANDARDIZATION_TRANSFORMS, register_dataset
from prismatic.vla.datasets.rlds.writer import write_rlds_dataset

DATASET_NAME = "libero_object_scripted"
DATASET_VERSION = "1.0.0"
#: the release's LIBERO dataset whose layout, config and standardization this one shares
RELEASE_DATASET = "libero_object_no_noops"
STATE_DIM, JOINT_DIM, ACTION_DIM = 8, 7, 7

EPISODE_METADATA_FEATURES: dict[str, Any] = {"task_index": np.int32, "placement_seed": np.int32,
                                             "noops_dropped": np.int32, "instruction": tfds.features.Text()}


def step_features(size: int) -> dict[str, Any]:
    """The tfds feature spec of one step (see the module docstring; the writer adds RLDS's step fields)."""
    return {
        "observation": {
            "image": tfds.features.Image(shape=(size, size, 3), encoding_format="jpeg"),
            "wrist_image": tfds.features.Image(shape=(size, size, 3), encoding_format="jpeg"),
            "state": tfds.features.Tensor(shape=(STATE_DIM,), dtype=np.float32),
            "joint_state": tfds.features.Tensor(shape=(JOINT_DIM,), dtype=np.float32),
        },
        "action": tfds.features.Tensor(shape=(ACTION_DIM,), dtype=np.float32),
        "language_instruction": tfds.features.Text(),
    }  # the writer adds RLDS's reward, discount, is_first, is_last and is_terminal


def write_dataset(episodes: Iterable[dict[str, Any]], data_dir: str | os.PathLike, *, size: int,
                  overwrite: bool = False, progress: bool = True) -> Path:
    """Write episodes (frames as encoded JPEG bytes, :func:`~prismatic.eval.libero.collect.encode_frames`) as
    ``data_dir/libero_object_scripted/<DATASET_VERSION>``; returns that folder."""
    return write_rlds_dataset(
        episodes, data_dir, DATASET_NAME, step_features=step_features(size),
        episode_metadata_features=EPISODE_METADATA_FEATURES, version=DATASET_VERSION,
        description="LIBERO-Object scripted-expert demonstrations (random placements, successful episodes).",
        overwrite=overwrite, progress=progress)


register_dataset(DATASET_NAME, dict(OXE_DATASET_CONFIGS[RELEASE_DATASET]),
                 OXE_STANDARDIZATION_TRANSFORMS[RELEASE_DATASET], overwrite=True)
