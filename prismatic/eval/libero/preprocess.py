"""What the LIBERO evaluation does to an observation before the policy sees it, and to an action before the robot
executes it, as the OpenVLA release's evaluation does (and OpenVLA-OFT's, which is the same per frame).

Frames: rotated by 180° (LIBERO renders upside down and the training data were rotated the same way), encoded as
JPEG and decoded again (the RLDS datasets hold JPEG frames, so the model was trained on JPEG artefacts), resized to
the model's input size with Lanczos-3 and antialiasing (the training pipeline's resize), and, for a model trained
with random-crop augmentation, centre-cropped to 90 % of the area and resized back. The JPEG round trip and the
resize go through TensorFlow (a core dependency, imported on first use) because that is what produced the training
frames; the crop is :func:`prismatic.vla.image_ops.center_crop`, ``tf.image.crop_and_resize`` reproduced in NumPy
(the release crops with TF), the same crop the policy server applies for a checkpoint whose settings ask for it.

Actions: the model outputs the gripper as an absolute command in [0, 1] with 1 = open (SPEC §3); the LIBERO robot
takes -1 = open, +1 = close. So the gripper is mapped to [-1, +1], binarized by its sign, and inverted.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from prismatic.vla import image_ops
from prismatic.vla.image_ops import DEFAULT_CROP_AREA, rotate_180

#: the two cameras the release (primary) and OpenVLA-OFT (primary + wrist) feed their models
PRIMARY_CAMERA = "agentview_image"
WRIST_CAMERA = "robot0_eye_in_hand_image"
#: gripper conventions the post-processing knows (the names of ``PolicySettings.gripper``)
GRIPPER_OPEN_1 = "absolute_open_1"
GRIPPER_RAW = "raw"


def jpeg_resize(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """uint8 ``[H, W, 3]`` -> uint8 ``[h, w, 3]``: JPEG encode + decode (TF's defaults, quality 95), then the
    training pipeline's own resize (Lanczos-3, antialiased, rounded and clipped), as the release's ``resize_image``.

    TensorFlow comes in through the data pipeline's ``tf_setup`` (on first use), which hides the GPUs from it: on a
    GPU machine it would otherwise reserve their memory at the first op and starve the policy's model."""
    from prismatic.vla.datasets.pipeline.obs_transforms import resize_image
    from prismatic.vla.datasets.pipeline.tf_setup import hide_gpus_from_tensorflow, tf

    hide_gpus_from_tensorflow()
    encoded = tf.image.encode_jpeg(np.ascontiguousarray(image))
    decoded = tf.io.decode_image(encoded, expand_animations=False, dtype=tf.uint8)
    return resize_image(decoded, size).numpy()


def prepare_frame(raw: np.ndarray, size: tuple[int, int], center_crop: bool,
                  crop_area: float = DEFAULT_CROP_AREA) -> np.ndarray:
    """One camera frame as the release hands it to the model: rotate 180°, JPEG round trip + resize to ``size``,
    then (models trained with random crops) the release's centre crop."""
    frame = jpeg_resize(rotate_180(np.asarray(raw, dtype=np.uint8)), size)
    return image_ops.center_crop(frame, crop_area) if center_crop else frame


def quat_to_axis_angle(quat: np.ndarray) -> np.ndarray:
    """Quaternion ``(x, y, z, w)`` -> axis-angle vector (unit axis times angle in radians), robosuite's convention;
    the identity (``w`` at ±1) gives zeros."""
    q = np.asarray(quat, dtype=np.float64)
    w = float(np.clip(q[3], -1.0, 1.0))
    den = math.sqrt(1.0 - w * w)
    if math.isclose(den, 0.0):
        return np.zeros(3)
    return q[:3] * 2.0 * math.acos(w) / den


def robot_state(obs: Mapping[str, Any]) -> np.ndarray:
    """The 8-D state OpenVLA-OFT feeds its LIBERO models: end-effector position (3), axis-angle of its quaternion
    (3), the two gripper finger joint positions (2)."""
    return np.concatenate([np.asarray(obs["robot0_eef_pos"], dtype=np.float64),
                           quat_to_axis_angle(obs["robot0_eef_quat"]),
                           np.asarray(obs["robot0_gripper_qpos"], dtype=np.float64)])


def postprocess_action(action: np.ndarray, gripper: str = GRIPPER_OPEN_1) -> np.ndarray:
    """The model's action as the LIBERO robot takes it. ``absolute_open_1`` (every OpenVLA-family model): gripper
    ``g`` in [0, 1] -> ``sign(2 g - 1)`` (binarized; exactly 0.5 gives 0, as the release), then negated, so 1 (open)
    -> -1 and 0 (closed) -> +1. ``raw``: unchanged. Returns a new float64 array."""
    out = np.array(action, dtype=np.float64)
    if gripper == GRIPPER_RAW:
        return out
    if gripper != GRIPPER_OPEN_1:
        raise ValueError(f"unknown gripper convention {gripper!r}; use {GRIPPER_OPEN_1!r} (OpenVLA family: [0, 1], "
                         f"1 = open) or {GRIPPER_RAW!r} (pass actions through)")
    out[..., -1] = -np.sign(2.0 * out[..., -1] - 1.0)
    return out
