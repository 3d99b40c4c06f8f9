"""The pipeline's common trajectory schema, and the one standardization every format's raw trajectories go through.

A format's reader (:mod:`prismatic.vla.datasets.pipeline.formats`) yields *raw trajectories*: per-step features
stacked along time (``traj["observation"][k]`` ``[T, ...]``, ``traj["action"]`` ``[T, D]`` or a dict, step-level
``traj["language_instruction"]`` ``[T]``, ...) plus ``traj["episode_metadata"]`` (episode-level, *not* broadcast
along time). The dataset's standardization transform (its registry entry, :mod:`prismatic.vla.datasets.oxe`) maps
one to ``action`` (float32 ``[T, A]``), an ``observation`` dict holding the config's image / state keys, and
``language_instruction`` (``tf.string``, ``[T]`` or a scalar, which is broadcast); :func:`restructure_trajectory`
then gives the common schema (every leaf has leading dimension T)::

    observation:
        image_primary, image_secondary, image_wrist   tf.string [T] (encoded; "" where the camera is missing)
        proprio                                       float32 [T, P] (config's state keys; None keys -> zeros)
        timestep                                      int32 [T] (index of the step in its episode)
        pad_mask_dict: {image_*: bool [T]}            True where the camera is real, False where padded
    language_instruction                              tf.string [T]
    action                                            float32 [T, A]
    dataset_name                                      tf.string [T]
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, Mapping, Optional

from prismatic.vla.datasets.pipeline import traj_transforms
from prismatic.vla.datasets.pipeline.tf_setup import graph_fn, tf

CAMERAS = ("primary", "secondary", "wrist")
Trajectory = dict[str, Any]

if TYPE_CHECKING:
    from prismatic.vla.datasets.pipeline.formats import EpisodeSource, Split


def _as_encoded_frames(x: tf.Tensor, where: str) -> tf.Tensor:
    """Frames as encoded strings ``[T]``: strings pass; uint8 ``[T, H, W, C]`` tensors are PNG-encoded."""
    if x.dtype == tf.string:
        return x
    if x.dtype == tf.uint8 and x.shape.rank == 4:
        return tf.map_fn(tf.io.encode_png, x, fn_output_signature=tf.string)
    raise ValueError(f"{where}: expected encoded frames (tf.string [T]) or uint8 [T, H, W, C], got {x.dtype} {x.shape}")


def restructure_trajectory(traj: Trajectory, name: str, config: Mapping[str, Any]) -> Trajectory:
    """Map a standardized trajectory (the transform's output) to the common schema; see the module docstring.

    Raises ``ValueError`` while the pipeline is being built when a configured camera or state key is not in the
    observation, and (at read time) a ``tf.errors.InvalidArgumentError`` naming the dataset for a non-finite action.
    """
    if "action" not in traj:
        raise ValueError(f"dataset {name!r}: the standardization transform returned no 'action' (keys: {sorted(traj)})")
    action = traj["action"]
    if isinstance(action, Mapping):
        raise ValueError(
            f"dataset {name!r}: 'action' is still a dict ({sorted(action)}) after the standardization transform; "
            "the transform must concatenate it into one float tensor [T, A]"
        )
    action = tf.cast(action, tf.float32)
    if action.shape.rank != 2:
        raise ValueError(f"dataset {name!r}: action must be [T, A], got shape {action.shape}")
    action = tf.debugging.assert_all_finite(
        action, f"non-finite action (NaN or inf) in dataset {name!r}: fix the data or its standardization transform"
    )
    T = tf.shape(action)[0]
    obs = traj.get("observation", {})

    new_obs: dict[str, Any] = {"pad_mask_dict": {}}
    for cam in CAMERAS:
        key = config["image_obs_keys"].get(cam)
        out_key = f"image_{cam}"
        if key is None:
            new_obs[out_key] = tf.fill([T], "")
            new_obs["pad_mask_dict"][out_key] = tf.zeros([T], tf.bool)
            continue
        if key not in obs:
            raise ValueError(
                f"dataset {name!r}: image_obs_keys[{cam!r}] = {key!r} is not in the data's observation; "
                f"available keys: {sorted(obs)}"
            )
        new_obs[out_key] = _as_encoded_frames(obs[key], f"dataset {name!r}, observation[{key!r}]")
        new_obs["pad_mask_dict"][out_key] = tf.ones([T], tf.bool)

    state_parts = []
    for key in config.get("state_obs_keys") or []:
        if key is None:
            state_parts.append(tf.zeros([T, 1], tf.float32))
            continue
        if key not in obs:
            raise ValueError(
                f"dataset {name!r}: state_obs_keys entry {key!r} is not in the data's observation; "
                f"available keys: {sorted(obs)}"
            )
        part = tf.cast(obs[key], tf.float32)
        state_parts.append(part[:, None] if part.shape.rank == 1 else tf.reshape(part, [T, -1]))
    new_obs["proprio"] = tf.concat(state_parts, axis=-1) if state_parts else tf.zeros([T, 0], tf.float32)
    new_obs["timestep"] = tf.range(T, dtype=tf.int32)

    if "language_instruction" in traj:
        lang = tf.convert_to_tensor(traj["language_instruction"])
        if lang.dtype != tf.string:
            raise ValueError(f"dataset {name!r}: language_instruction must be tf.string, got {lang.dtype}")
        lang = tf.broadcast_to(lang, [T]) if lang.shape.rank == 0 else tf.reshape(lang, [T])
    else:
        lang = tf.fill([T], "")

    return {
        "observation": new_obs,
        "language_instruction": lang,
        "action": action,
        "dataset_name": tf.fill([T], name),
    }




def standardize_trajectories(
    ds: tf.data.Dataset,
    name: str,
    config: Mapping[str, Any],
    transform: Optional[Callable[[Trajectory], Trajectory]],
    *,
    skip_unlabeled: bool = True,
    num_parallel_calls: int = 1,
) -> tf.data.Dataset:
    """Raw trajectories (of any format's reader) -> the common schema, with the config's trajectory-level filters.

    Applied in order: the standardization transform, :func:`restructure_trajectory`, ``drop_first_transition``
    (config key, Bridge), ``filter_noops`` (config key, LIBERO-style; ``noop_threshold`` tunes it), dropping empty
    trajectories, and (with ``skip_unlabeled``) dropping trajectories without a language instruction. The statistics
    and the training stream both read through here, so they see the same transitions.
    """

    def standardize(traj: Trajectory) -> Trajectory:
        if transform is not None:
            traj = transform(traj)
        return restructure_trajectory(traj, name, config)

    ds = ds.map(graph_fn(standardize), num_parallel_calls=max(1, num_parallel_calls), deterministic=True)
    if config.get("drop_first_transition", False):
        ds = ds.map(graph_fn(traj_transforms.drop_first_transition), num_parallel_calls=max(1, num_parallel_calls))
    if config.get("filter_noops", False):
        threshold = float(config.get("noop_threshold", traj_transforms.DEFAULT_NOOP_THRESHOLD))
        ds = ds.map(
            graph_fn(lambda t: traj_transforms.filter_noop_transitions(t, threshold)),
            num_parallel_calls=max(1, num_parallel_calls),
        )
    ds = ds.filter(graph_fn(lambda t: traj_transforms.trajectory_length(t) > 0))
    if skip_unlabeled:
        ds = ds.filter(graph_fn(traj_transforms.has_language))
    return ds


def read_standardized_trajectories(
    source: EpisodeSource,
    split: Split,
    name: str,
    config: Mapping[str, Any],
    transform: Optional[Callable[[Trajectory], Trajectory]],
    *,
    shuffle: bool,
    seed: int,
    skip_unlabeled: bool = True,
    num_parallel_reads: int = 1,
    num_parallel_calls: int = 1,
    decode_images: bool = True,
) -> tf.data.Dataset:
    """The episodes of ``split`` of a source in any format, in the common schema with the config's filters
    (:func:`standardize_trajectories`). The statistics and the training stream both read through here."""
    ds = source.read_raw_trajectories(split, shuffle=shuffle, seed=seed, num_parallel_reads=num_parallel_reads,
                                      decode_images=decode_images)
    return standardize_trajectories(ds, name, config, transform, skip_unlabeled=skip_unlabeled,
                                    num_parallel_calls=num_parallel_calls)
