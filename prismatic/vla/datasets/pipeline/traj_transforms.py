"""Trajectory-level tf.data operations on the common schema (every leaf of a trajectory has leading dim T).

These are the operations the reference pipeline takes from the git-only ``dlimp`` package, written from what they
must do: drop Bridge's all-zero first transition, drop no-op transitions (LIBERO), skip unlabeled trajectories,
cut trajectories into windows (observation history + future action chunk, with padding masks), and flatten
trajectories into a stream of frames.
"""

from __future__ import annotations

from typing import Any

from prismatic.vla.datasets.pipeline.tf_setup import graph_fn, tf

Trajectory = dict[str, Any]

#: L2 norm of the non-gripper action dims below which a transition counts as motionless (as in the LIBERO data).
DEFAULT_NOOP_THRESHOLD = 1e-4


def trajectory_length(traj: Trajectory) -> tf.Tensor:
    """T, read off the action tensor."""
    return tf.shape(traj["action"])[0]


def drop_first_transition(traj: Trajectory) -> Trajectory:
    """Drop step 0 of every leaf (Bridge records an all-zero action there, which teaches a policy to freeze)."""
    return tf.nest.map_structure(lambda x: x[1:], traj)


def noop_mask(action: tf.Tensor, threshold: float = DEFAULT_NOOP_THRESHOLD) -> tf.Tensor:
    """bool ``[T]``: True where a transition is a no-op.

    A no-op has near-zero motion (L2 norm of every dim but the last, the gripper, below ``threshold``) *and* leaves
    the gripper command unchanged from the previous step (step 0 compares with itself, so it only needs to be
    motionless). Works for any action width (7-D EEF, 4-D Meta-World, ...).
    """
    motion = tf.norm(action[:, :-1], axis=-1)
    gripper = action[:, -1]
    previous = tf.concat([gripper[:1], gripper[:-1]], axis=0)
    return (motion < threshold) & (tf.abs(gripper - previous) < 1e-6)


def filter_noop_transitions(traj: Trajectory, threshold: float = DEFAULT_NOOP_THRESHOLD) -> Trajectory:
    """Keep only the transitions that are not no-ops (see :func:`noop_mask`)."""
    keep = tf.logical_not(noop_mask(traj["action"], threshold))
    return tf.nest.map_structure(lambda x: tf.boolean_mask(x, keep), traj)


def has_language(traj: Trajectory) -> tf.Tensor:
    """True when every step has a non-empty (non-whitespace) instruction; others are skipped for VLA training."""
    stripped = tf.strings.strip(traj["language_instruction"])
    return tf.reduce_all(tf.strings.length(stripped) > 0)


def chunk_act_obs(traj: Trajectory, window_size: int = 1, future_action_window_size: int = 0) -> Trajectory:
    """Give every step its observation history and its action chunk, with padding masks.

    For step t: observations of steps ``t - window_size + 1 .. t`` (``observation[k]`` becomes
    ``[T, window_size, ...]``) and actions of steps ``t - window_size + 1 .. t + future_action_window_size``
    (``action`` becomes ``[T, window_size + future_action_window_size, A]``). Indices before the episode start
    repeat step 0 and indices past its end repeat the last step; ``observation["pad_mask"]`` (``[T, window]``)
    and ``action_pad_mask`` (``[T, window + future]``) are False there. The current step is history index
    ``window_size - 1``. OpenVLA uses ``window_size=1, future_action_window_size=0``.
    """
    if window_size < 1 or future_action_window_size < 0:
        raise ValueError(
            "window_size must be >= 1 and future_action_window_size >= 0, "
            f"got {window_size}, {future_action_window_size}"
        )
    T = trajectory_length(traj)
    steps = tf.range(T)[:, None]
    history = steps + tf.range(-window_size + 1, 1)[None, :]  # [T, W]
    chunk = steps + tf.range(-window_size + 1, future_action_window_size + 1)[None, :]  # [T, W + F]
    history_clamped = tf.maximum(history, 0)
    chunk_clamped = tf.clip_by_value(chunk, 0, T - 1)

    out = dict(traj)
    observation = tf.nest.map_structure(lambda x: tf.gather(x, history_clamped), traj["observation"])
    observation["pad_mask"] = history >= 0
    out["observation"] = observation
    out["action"] = tf.gather(traj["action"], chunk_clamped)
    out["action_pad_mask"] = (chunk >= 0) & (chunk < T)
    return out


def _frames_of(traj: Trajectory) -> tf.data.Dataset:
    # ``unbatch`` moves or copies each frame into tensors of its own; ``from_tensor_slices`` would hand out views
    # into the trajectory's tensors (same order, same frames, measured free of extra cost).
    return tf.data.Dataset.from_tensors(traj).unbatch()


def flatten_to_frames(
    trajectories: tf.data.Dataset, cycle_length: int = 1, num_parallel_calls: int = 1
) -> tf.data.Dataset:
    """Trajectories -> frames, interleaving ``cycle_length`` trajectories at a time.

    Every frame owns its tensors. A slice (``from_tensor_slices``) shares its parent's buffer, so each frame waiting
    in the shuffle buffer would keep its whole trajectory alive, every encoded image of it: on the quick start's
    data the pipeline alone grew by 0.4-0.8 GB at each epoch (docs/benchmarks.md, "Host memory of the data
    pipeline").

    The order depends on ``cycle_length`` only; ``num_parallel_calls`` changes the speed, not the order.
    """
    return trajectories.interleave(
        graph_fn(_frames_of),
        cycle_length=max(1, cycle_length),
        block_length=1,
        num_parallel_calls=max(1, min(num_parallel_calls, cycle_length)),
        deterministic=True,
    )
