"""Small TensorFlow helpers the per-dataset standardization transforms are built from.

Two families: gripper conventions (every dataset is mapped to an *absolute* gripper command with 1 = open and
0 = closed, SPEC §3) and rotation conversions between roll-pitch-yaw, quaternions and rotation matrices.

Rotation conventions, shared by every function here (and by scipy's ``Rotation.from_euler("xyz", ...)``):

* roll-pitch-yaw ``(r, p, y)`` are *extrinsic* rotations about the fixed x, y and z axes, so the matrix is
  ``R = Rz(y) @ Ry(p) @ Rx(r)``;
* quaternions are stored scalar-last, ``(x, y, z, w)``.

All functions work on any leading batch shape (``[..., 3]``, ``[..., 4]``, ``[..., 3, 3]``).
"""

from __future__ import annotations

from typing import Any

from prismatic.vla.datasets.oxe.registry import Trajectory
from prismatic.vla.datasets.pipeline.tf_setup import tf

#: gripper values above this count as fully open, below ``GRIPPER_CLOSED_THRESHOLD`` as fully closed (SPEC §5)
GRIPPER_OPEN_THRESHOLD = 0.95
GRIPPER_CLOSED_THRESHOLD = 0.05
#: a relative gripper command counts as "open" / "close" beyond this magnitude; smaller means "no change"
RELATIVE_GRIPPER_DEADBAND = 0.1


# === Gripper conventions ===


def _fill_backward(values: tf.Tensor, known: tf.Tensor, default: tf.Tensor) -> tf.Tensor:
    """Replace each unknown entry of the 1-D ``values`` by the next known entry after it (``default`` if none)."""
    return tf.scan(
        lambda carry, elem: tf.where(elem[1], elem[0], carry), (values, known), initializer=default, reverse=True
    )


def _fill_forward(values: tf.Tensor, known: tf.Tensor, default: tf.Tensor) -> tf.Tensor:
    """Replace each unknown entry of the 1-D ``values`` by the last known entry before it (``default`` if none)."""
    return tf.scan(lambda carry, elem: tf.where(elem[1], elem[0], carry), (values, known), initializer=default)


def binarize_gripper_actions(
    actions: tf.Tensor,
    open_threshold: float = GRIPPER_OPEN_THRESHOLD,
    closed_threshold: float = GRIPPER_CLOSED_THRESHOLD,
) -> tf.Tensor:
    """Binarize a continuous absolute gripper signal ``[T]`` in [0, 1] (1 = open) to exactly 0 / 1.

    Values above ``open_threshold`` become 1 and values below ``closed_threshold`` become 0. A value in between
    is the gripper *moving*, so it takes the state the gripper settles into next (the next settled value in
    time). Trailing in-between values with no settled value after them are rounded at 0.5.
    """
    actions = tf.cast(actions, tf.float32)
    if actions.shape.rank != 1:
        raise ValueError(f"binarize_gripper_actions expects a 1-D gripper signal, got shape {actions.shape}")
    is_open = actions > open_threshold
    settled = is_open | (actions < closed_threshold)
    default = tf.cond(tf.size(actions) > 0, lambda: tf.cast(actions[-1] > 0.5, tf.float32), lambda: tf.constant(1.0))
    return _fill_backward(tf.cast(is_open, tf.float32), settled, default)


def rel2abs_gripper_actions(actions: tf.Tensor, deadband: float = RELATIVE_GRIPPER_DEADBAND) -> tf.Tensor:
    """Turn relative gripper commands ``[T]`` (+1 = close, -1 = open, ~0 = keep) into absolute ones (1 = open).

    Each step holds the last open/close command issued up to it. Before the first command the gripper is taken
    to be in the opposite state (a first "close" implies it was open until then); with no command at all the
    gripper stays open for the whole trajectory.
    """
    actions = tf.cast(actions, tf.float32)
    closing, opening = actions > deadband, actions < -deadband
    commanded = closing | opening
    absolute = tf.cast(opening, tf.float32)  # 1 = open, 0 = closed, where a command was given
    initial = tf.cond(
        tf.reduce_any(commanded),
        lambda: 1.0 - tf.boolean_mask(absolute, commanded)[0],
        lambda: tf.constant(1.0),
    )
    return _fill_forward(absolute, commanded, initial)


def invert_gripper_actions(actions: tf.Tensor) -> tf.Tensor:
    """Flip a gripper signal in [0, 1] between "1 = closed" and "1 = open" (``1 - a``)."""
    return 1.0 - tf.cast(actions, tf.float32)


def clip_and_invert_gripper_actions(actions: tf.Tensor) -> tf.Tensor:
    """Map a gripper command in [-1, 1] with +1 = close (robosuite style) to [0, 1] with 1 = open."""
    return invert_gripper_actions(tf.clip_by_value(tf.cast(actions, tf.float32), 0.0, 1.0))


# === Rotation conversions ===


def euler_to_rotation_matrix(rpy: tf.Tensor) -> tf.Tensor:
    """Roll-pitch-yaw ``[..., 3]`` -> rotation matrix ``[..., 3, 3]`` (``Rz @ Ry @ Rx``)."""
    rpy = tf.convert_to_tensor(rpy, dtype=tf.float32)
    cr, cp, cy = tf.unstack(tf.cos(rpy), axis=-1)
    sr, sp, sy = tf.unstack(tf.sin(rpy), axis=-1)
    rows = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    return tf.stack([tf.stack(row, axis=-1) for row in rows], axis=-2)


def rotation_matrix_to_euler(matrix: tf.Tensor, gimbal_eps: float = 1e-6) -> tf.Tensor:
    """Rotation matrix ``[..., 3, 3]`` -> roll-pitch-yaw ``[..., 3]``, pitch in [-pi/2, pi/2].

    At gimbal lock (pitch = +-pi/2) roll and yaw are not separable; roll is then set to 0 and yaw carries the
    whole remaining rotation, which reproduces the same matrix.
    """
    m = tf.convert_to_tensor(matrix, dtype=tf.float32)
    r20 = m[..., 2, 0]
    pitch = tf.asin(tf.clip_by_value(-r20, -1.0, 1.0))
    locked = tf.abs(r20) > 1.0 - gimbal_eps
    roll = tf.where(locked, tf.zeros_like(r20), tf.atan2(m[..., 2, 1], m[..., 2, 2]))
    yaw = tf.where(locked, tf.atan2(-m[..., 0, 1], m[..., 1, 1]), tf.atan2(m[..., 1, 0], m[..., 0, 0]))
    return tf.stack([roll, pitch, yaw], axis=-1)


def quaternion_to_rotation_matrix(quat: tf.Tensor) -> tf.Tensor:
    """Quaternion ``[..., 4]`` as ``(x, y, z, w)`` -> rotation matrix ``[..., 3, 3]`` (normalizes first)."""
    q = tf.convert_to_tensor(quat, dtype=tf.float32)
    x, y, z, w = tf.unstack(q / tf.norm(q, axis=-1, keepdims=True), axis=-1)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    return tf.stack([tf.stack(row, axis=-1) for row in rows], axis=-2)


def rotation_matrix_to_quaternion(matrix: tf.Tensor) -> tf.Tensor:
    """Rotation matrix ``[..., 3, 3]`` -> unit quaternion ``[..., 4]`` as ``(x, y, z, w)`` with ``w >= 0``.

    Uses the numerically stable branch for each matrix: the one whose pivot (trace or a diagonal entry) is largest.
    """
    m = tf.convert_to_tensor(matrix, dtype=tf.float32)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    sum01, sum02, sum12 = m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]
    diff21, diff02, diff10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    # four candidate quaternions (x, y, z, w), each scaled by 4 * its pivot component
    candidates = tf.stack(
        [
            tf.stack([diff21, diff02, diff10, 1 + trace], axis=-1),
            tf.stack([1 + m00 - m11 - m22, sum01, sum02, diff21], axis=-1),
            tf.stack([sum01, 1 - m00 + m11 - m22, sum12, diff02], axis=-1),
            tf.stack([sum02, sum12, 1 - m00 - m11 + m22, diff10], axis=-1),
        ],
        axis=-2,
    )  # [..., 4 branches, 4]
    best = tf.argmax(tf.stack([trace, m00, m11, m22], axis=-1), axis=-1)
    quat = tf.gather(candidates, best, axis=-2, batch_dims=len(m.shape) - 2)
    quat = quat / tf.norm(quat, axis=-1, keepdims=True)
    return tf.where(quat[..., 3:] < 0, -quat, quat)


def euler_to_quaternion(rpy: tf.Tensor) -> tf.Tensor:
    """Roll-pitch-yaw ``[..., 3]`` -> quaternion ``[..., 4]`` as ``(x, y, z, w)`` with ``w >= 0``."""
    rpy = tf.convert_to_tensor(rpy, dtype=tf.float32)
    cr, cp, cy = tf.unstack(tf.cos(rpy / 2), axis=-1)
    sr, sp, sy = tf.unstack(tf.sin(rpy / 2), axis=-1)
    quat = tf.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    )
    return tf.where(quat[..., 3:] < 0, -quat, quat)


def quaternion_to_euler(quat: tf.Tensor) -> tf.Tensor:
    """Quaternion ``[..., 4]`` as ``(x, y, z, w)`` -> roll-pitch-yaw ``[..., 3]``."""
    return rotation_matrix_to_euler(quaternion_to_rotation_matrix(quat))


# === Trajectory building blocks of the per-dataset transforms ===
_NOT_PER_STEP = ("episode_metadata",)


def as_column(x: tf.Tensor) -> tf.Tensor:
    """``[T]`` or ``[T, 1]`` -> float32 ``[T, 1]``."""
    x = tf.cast(x, tf.float32)
    return x[:, None] if x.shape.rank == 1 else x


def eef_action(translation: tf.Tensor, rotation: tf.Tensor, gripper: tf.Tensor) -> tf.Tensor:
    """Assemble the 7-D ``EEF_POS`` action ``[T, 7]`` (float32) from its three parts."""
    return tf.concat([tf.cast(translation, tf.float32), tf.cast(rotation, tf.float32), as_column(gripper)], axis=-1)


def language_from_observation(traj: Trajectory, key: str = "natural_language_instruction") -> Trajectory:
    """Move the step-level instruction the dataset keeps in ``observation`` to ``traj["language_instruction"]``."""
    traj["language_instruction"] = traj["observation"].pop(key)
    return traj


def slice_steps(tree: Any, steps: slice) -> Any:
    """Apply ``steps`` to the time axis of every per-step tensor in a (nested) trajectory dict."""
    if isinstance(tree, dict):
        return {k: v if k in _NOT_PER_STEP else slice_steps(v, steps) for k, v in tree.items()}
    return tree[steps]


def relabel_from_state(traj: Trajectory, state_key: str = "state") -> Trajectory:
    """Replace the 6 motion dimensions of ``action`` by the achieved state change (Bridge's convention).

    ``action[t, :6] = state[t + 1, :6] - state[t, :6]`` (xyz and roll-pitch-yaw, no angle wrapping, as in the
    reference pipeline whose statistics the released checkpoints carry). The last step has no next state and is
    dropped, so the trajectory gets one step shorter; the gripper dimension is kept as is.
    """
    state = traj["observation"][state_key]
    movement = tf.cast(state[1:, :6] - state[:-1, :6], tf.float32)
    relabeled = slice_steps(traj, slice(None, -1))
    relabeled["action"] = tf.concat([movement, relabeled["action"][:, 6:]], axis=-1)
    return relabeled


def decode_zlib_floats(x: tf.Tensor, width: int) -> tf.Tensor:
    """Decode a ``[T]`` tensor of zlib-compressed raw float32 bytes to ``[T, width]``; pass float tensors through."""
    if x.dtype != tf.string:
        return tf.cast(x, tf.float32)
    raw = tf.io.decode_raw(tf.io.decode_compressed(x, compression_type="ZLIB"), tf.float32)
    return tf.reshape(raw, [-1, width])
