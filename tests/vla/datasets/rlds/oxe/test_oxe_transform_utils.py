"""Gripper-convention and rotation helpers of ``oxe.transform_utils`` against hand values and scipy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from prismatic.vla.datasets.oxe.transform_utils import (
    binarize_gripper_actions,
    clip_and_invert_gripper_actions,
    euler_to_quaternion,
    euler_to_rotation_matrix,
    invert_gripper_actions,
    quaternion_to_euler,
    quaternion_to_rotation_matrix,
    rel2abs_gripper_actions,
    rotation_matrix_to_euler,
    rotation_matrix_to_quaternion,
)
from prismatic.vla.datasets.pipeline.tf_setup import tf


def np_(x: tf.Tensor) -> np.ndarray:
    return x.numpy()


# === Gripper conventions ===


@pytest.mark.parametrize(
    ("signal", "expected"),
    [
        ([1.0, 1.0, 0.0, 0.0], [1, 1, 0, 0]),  # already settled
        ([0.96, 0.04, 0.951, 0.049], [1, 0, 1, 0]),  # just past the 0.95 / 0.05 thresholds
        ([1.0, 0.95, 0.05, 0.0], [1, 0, 0, 0]),  # exactly at a threshold is still moving -> next settled (0)
        ([0.0, 0.3, 0.7, 1.0], [0, 1, 1, 1]),  # opening: in-between values take the state reached next
        ([1.0, 0.8, 0.2, 0.0, 0.5, 0.99], [1, 0, 0, 0, 1, 1]),
        ([1.0, 0.7], [1, 1]),  # trailing in-between value, nothing settled after it: rounded at 0.5
        ([0.0, 0.3], [0, 0]),
    ],
)
def test_binarize_gripper_actions(signal: list[float], expected: list[int]) -> None:
    out = np_(binarize_gripper_actions(tf.constant(signal)))
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, expected)


def test_binarize_rejects_a_batch_and_accepts_empty() -> None:
    with pytest.raises(ValueError, match="1-D"):
        binarize_gripper_actions(tf.zeros([2, 3]))
    assert np_(binarize_gripper_actions(tf.zeros([0]))).shape == (0,)


@pytest.mark.parametrize(
    ("relative", "expected"),
    [
        ([0, 0, 1, 0, 0, -1, 0], [1, 1, 0, 0, 0, 1, 1]),  # first command "close": open before it
        ([0, -1, 0, 1], [0, 1, 1, 0]),  # first command "open": closed before it
        ([0, 0, 0], [1, 1, 1]),  # never commanded: open throughout
        ([0.05, -0.09, 0.5, 0.0], [1, 1, 0, 0]),  # |a| <= 0.1 is "no change"
        ([1, 1, -1, -1], [0, 0, 1, 1]),
    ],
)
def test_rel2abs_gripper_actions(relative: list[float], expected: list[int]) -> None:
    np.testing.assert_array_equal(np_(rel2abs_gripper_actions(tf.constant(relative, tf.float32))), expected)


def test_rel2abs_on_empty_trajectory() -> None:
    assert np_(rel2abs_gripper_actions(tf.zeros([0]))).shape == (0,)


def test_invert_and_clip_invert() -> None:
    np.testing.assert_allclose(np_(invert_gripper_actions(tf.constant([0.0, 0.25, 1.0]))), [1.0, 0.75, 0.0])
    np.testing.assert_allclose(
        np_(clip_and_invert_gripper_actions(tf.constant([-1.0, -0.3, 0.4, 1.0, 2.0]))), [1.0, 1.0, 0.6, 0.0, 0.0]
    )


# === Rotations ===

RNG = np.random.default_rng(7)
EULERS = np.concatenate(
    [
        RNG.uniform([-np.pi, -np.pi / 2 + 1e-2, -np.pi], [np.pi, np.pi / 2 - 1e-2, np.pi], (64, 3)),
        [[0, 0, 0], [np.pi / 2, 0, 0], [0, 0, -np.pi / 2], [0.3, -1.2, 2.9]],
    ]
).astype(np.float32)


def _canonical(quat: np.ndarray) -> np.ndarray:
    return quat * np.where(quat[..., 3:] < 0, -1.0, 1.0)


def test_euler_to_rotation_matrix_matches_scipy_extrinsic_xyz() -> None:
    expected = Rotation.from_euler("xyz", EULERS).as_matrix()
    np.testing.assert_allclose(np_(euler_to_rotation_matrix(EULERS)), expected, atol=1e-5)


def test_euler_quaternion_round_trip_matches_scipy() -> None:
    quat = np_(euler_to_quaternion(EULERS))
    np.testing.assert_allclose(quat, _canonical(Rotation.from_euler("xyz", EULERS).as_quat()), atol=1e-5)
    np.testing.assert_allclose(np_(quaternion_to_euler(quat)), EULERS, atol=1e-4)


def test_matrix_quaternion_round_trip_matches_scipy() -> None:
    rotations = Rotation.random(64, random_state=3)
    matrices = rotations.as_matrix().astype(np.float32)
    quat = np_(rotation_matrix_to_quaternion(matrices))
    np.testing.assert_allclose(quat, _canonical(rotations.as_quat()), atol=1e-5)
    np.testing.assert_allclose(np_(quaternion_to_rotation_matrix(quat)), matrices, atol=1e-5)
    np.testing.assert_allclose(np_(rotation_matrix_to_euler(matrices)), rotations.as_euler("xyz"), atol=1e-4)


def test_known_values() -> None:
    half = np.sqrt(0.5)
    np.testing.assert_allclose(np_(quaternion_to_euler([0.0, 0.0, half, half])), [0, 0, np.pi / 2], atol=1e-6)
    np.testing.assert_allclose(np_(euler_to_quaternion([np.pi / 2, 0.0, 0.0])), [half, 0, 0, half], atol=1e-6)
    np.testing.assert_allclose(np_(quaternion_to_euler([0.0, 0.0, 0.0, 2.0])), [0, 0, 0], atol=1e-6)  # unnormalized


def test_gimbal_lock_reproduces_the_matrix() -> None:
    locked = np.array([[0.4, np.pi / 2, -0.7], [1.1, -np.pi / 2, 0.2]], np.float32)
    matrices = np_(euler_to_rotation_matrix(locked))
    recovered = np_(rotation_matrix_to_euler(matrices))
    assert np.allclose(recovered[:, 0], 0.0)
    np.testing.assert_allclose(np_(euler_to_rotation_matrix(recovered)), matrices, atol=1e-4)


def test_batch_shapes_are_kept() -> None:
    rpy = np.zeros((2, 5, 3), np.float32)
    assert np_(euler_to_rotation_matrix(rpy)).shape == (2, 5, 3, 3)
    assert np_(euler_to_quaternion(rpy)).shape == (2, 5, 4)
    assert np_(rotation_matrix_to_quaternion(np_(euler_to_rotation_matrix(rpy)))).shape == (2, 5, 4)
