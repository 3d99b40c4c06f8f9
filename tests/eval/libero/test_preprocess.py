"""The frames and actions of the LIBERO harness against the release's functions, reimplemented here from their
documented behaviour with TensorFlow (``tf.image.encode_jpeg`` / ``decode_jpeg``, ``tf.image.resize(method=
'lanczos3', antialias=True)`` with round / clip / uint8, and ``tf.image.crop_and_resize`` on the centred box of area
0.9 through ``convert_image_dtype``), on real observations and on fixed random frames."""

from __future__ import annotations

import numpy as np
import pytest
import tensorflow as tf
from robosuite.utils.transform_utils import quat2axisangle

from prismatic.eval.libero.preprocess import (GRIPPER_OPEN_1, GRIPPER_RAW, PRIMARY_CAMERA, WRIST_CAMERA, jpeg_resize,
                                              postprocess_action, prepare_frame, quat_to_axis_angle, robot_state)
from prismatic.vla.image_ops import center_crop


def reference_resize(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    decoded = tf.io.decode_jpeg(tf.image.encode_jpeg(image))
    resized = tf.image.resize(decoded, size, method="lanczos3", antialias=True)
    return tf.cast(tf.clip_by_value(tf.round(resized), 0, 255), tf.uint8).numpy()


def reference_crop(image: np.ndarray, area: float = 0.9) -> np.ndarray:
    floats = tf.image.convert_image_dtype(tf.convert_to_tensor(image), tf.float32)[None]
    side = tf.reshape(tf.clip_by_value(tf.sqrt(area), 0, 1), (1,))
    offset = (1 - side) / 2
    boxes = tf.stack([offset, offset, offset + side, offset + side], axis=1)
    out = tf.image.crop_and_resize(floats, boxes, tf.range(1), image.shape[:2])[0]
    return tf.image.convert_image_dtype(tf.clip_by_value(out, 0, 1), tf.uint8, saturate=True).numpy()


def reference_frame(raw: np.ndarray, crop: bool) -> np.ndarray:
    frame = reference_resize(np.ascontiguousarray(raw[::-1, ::-1]), (224, 224))  # the 180° rotation first
    return reference_crop(frame) if crop else frame


@pytest.mark.slow
@pytest.mark.parametrize("camera", [PRIMARY_CAMERA, WRIST_CAMERA])
@pytest.mark.parametrize("crop", [False, True], ids=["no-crop", "crop"])
def test_real_frames_get_the_release_pixels(settled_obs, camera: str, crop: bool) -> None:
    raw = settled_obs[camera]
    assert raw.shape == (256, 256, 3) and raw.dtype == np.uint8
    ours = prepare_frame(raw, (224, 224), center_crop=crop)
    np.testing.assert_array_equal(ours, reference_frame(raw, crop))
    assert not np.array_equal(ours, reference_frame(raw[::-1, ::-1], crop))  # the rotation matters


@pytest.mark.parametrize("seed", range(3))
def test_fixed_random_frames_resize_and_crop_exactly(seed: int) -> None:
    image = np.random.default_rng(seed).integers(0, 256, (256, 256, 3), dtype=np.uint8)
    for crop in (False, True):
        np.testing.assert_array_equal(prepare_frame(image, (224, 224), crop), reference_frame(image, crop))
    np.testing.assert_array_equal(jpeg_resize(image, (224, 224)), reference_resize(image, (224, 224)))
    small = image[:224, :224].copy()
    np.testing.assert_array_equal(center_crop(small), reference_crop(small))
    np.testing.assert_array_equal(center_crop(image[:100, :160].copy(), 0.8),
                                  reference_crop(image[:100, :160].copy(), 0.8))


@pytest.mark.slow
def test_state_is_eef_pos_axis_angle_and_gripper_qpos(settled_obs) -> None:
    state = robot_state(settled_obs)
    assert state.shape == (8,)
    np.testing.assert_allclose(state[:3], settled_obs["robot0_eef_pos"])
    np.testing.assert_allclose(state[3:6], quat2axisangle(settled_obs["robot0_eef_quat"].copy()), atol=1e-12)
    np.testing.assert_allclose(state[6:], settled_obs["robot0_gripper_qpos"])


@pytest.mark.parametrize("seed", range(4))
def test_axis_angle_matches_robosuite(seed: int) -> None:
    quat = np.random.default_rng(seed).normal(size=4)
    quat /= np.linalg.norm(quat)
    np.testing.assert_allclose(quat_to_axis_angle(quat), quat2axisangle(quat.copy()), atol=1e-12)
    np.testing.assert_array_equal(quat_to_axis_angle(np.array([0.0, 0.0, 0.0, 1.0])), np.zeros(3))
    np.testing.assert_allclose(quat_to_axis_angle(np.array([0.0, 0.0, np.sin(0.5), np.cos(0.5)])), [0, 0, 1.0])


#: model gripper output -> what the LIBERO robot gets (-1 = open, +1 = close), the release's normalize + invert
GRIPPER_TABLE = [(1.0, -1.0), (0.0, 1.0), (0.9, -1.0), (0.51, -1.0), (0.49, 1.0), (0.1, 1.0), (0.5, 0.0),
                 (1.3, -1.0), (-0.2, 1.0)]


@pytest.mark.parametrize("model_value,robot_value", GRIPPER_TABLE)
def test_gripper_is_mapped_binarized_and_inverted(model_value: float, robot_value: float) -> None:
    action = np.array([0.1, -0.2, 0.3, 0.01, 0.02, -0.03, model_value])
    out = postprocess_action(action, GRIPPER_OPEN_1)
    assert out[-1] == robot_value
    np.testing.assert_array_equal(out[:6], action[:6])
    assert action[-1] == model_value  # the input is not modified


def test_gripper_on_chunks_and_raw_convention() -> None:
    chunk = np.array([[0, 0, 0, 0, 0, 0, 1.0], [0, 0, 0, 0, 0, 0, 0.0]])
    np.testing.assert_array_equal(postprocess_action(chunk)[:, -1], [-1.0, 1.0])
    np.testing.assert_array_equal(postprocess_action(chunk, GRIPPER_RAW), chunk)
    with pytest.raises(ValueError, match="unknown gripper convention 'closed_1'.*absolute_open_1"):
        postprocess_action(chunk, "closed_1")
