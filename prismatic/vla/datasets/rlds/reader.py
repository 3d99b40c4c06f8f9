"""Read an RLDS dataset with tensorflow-datasets and restructure it to the pipeline's common schema.

An RLDS episode is ``{"steps": <per-step features>, "episode_metadata": {...}}``. It is read with
``SkipDecoding`` on the steps, so every per-step feature arrives stacked along time and camera frames stay encoded
(PNG / JPEG bytes, ``tf.string [T]``): they are decoded only after shuffling (see ``obs_transforms``), which keeps
shuffle buffers small.

The *raw trajectory* handed to a dataset's standardization transform is the stacked steps dict
(``traj["observation"][k]`` ``[T, ...]``, ``traj["action"]`` ``[T, D]`` or a dict, step-level
``traj["language_instruction"]`` ``[T]``, ``reward``, ``is_first``, ...) plus ``traj["episode_metadata"]`` (the
episode-level features, *not* broadcast along time). The transform returns ``action`` (float32 ``[T, A]``), an
``observation`` dict holding the config's image / state keys, and ``language_instruction`` (``tf.string``, ``[T]``
or a scalar, which is broadcast).

The common schema (every leaf has leading dimension T) is::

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

import os
from typing import Any, Callable, Mapping, Optional

import tensorflow_datasets as tfds

from prismatic.vla.datasets.rlds import traj_transforms
from prismatic.vla.datasets.rlds.tf_setup import graph_fn, tf

CAMERAS = ("primary", "secondary", "wrist")
Trajectory = dict[str, Any]


# --------------------------------------------------------------------------------------------------------------
# Builders and splits
# --------------------------------------------------------------------------------------------------------------


class DatasetNotFoundError(FileNotFoundError):
    """An RLDS dataset is not under the given ``data_dir``; the message lists what is there."""


def describe_data_dir(data_dir: str | os.PathLike) -> str:
    """A one-line inventory of ``data_dir`` (datasets and their versions), for error messages."""
    data_dir = os.fspath(data_dir)
    if not tf.io.gfile.isdir(data_dir):
        return f"{data_dir!r} does not exist or is not a folder"
    entries = []
    for entry in sorted(tf.io.gfile.listdir(data_dir)):
        entry = entry.rstrip("/")
        sub = os.path.join(data_dir, entry)
        if not tf.io.gfile.isdir(sub):
            continue
        versions = sorted(
            v.rstrip("/")
            for v in tf.io.gfile.listdir(sub)
            if tf.io.gfile.exists(os.path.join(sub, v.rstrip("/"), "dataset_info.json"))
        )
        entries.append(f"{entry} ({', '.join(versions)})" if versions else f"{entry} (no prepared version)")
    return f"{data_dir!r} holds: {', '.join(entries)}" if entries else f"{data_dir!r} is empty"


def _prepared_versions(dataset_dir: str) -> list[str]:
    if not tf.io.gfile.isdir(dataset_dir):
        return []
    versions = []
    for v in tf.io.gfile.listdir(dataset_dir):
        v = v.rstrip("/")
        try:
            tfds.core.Version(v)
        except ValueError:
            continue
        if tf.io.gfile.exists(os.path.join(dataset_dir, v, "dataset_info.json")):
            versions.append(v)
    return sorted(versions, key=tfds.core.Version)


def load_builder(name: str, data_dir: str | os.PathLike) -> tfds.core.DatasetBuilder:
    """The tfds builder of a prepared RLDS dataset ``data_dir/name/<version>`` (``name:1.0.0`` picks a version).

    The builder is read from the files on disk (``dataset_info.json`` / ``features.json``), never from a builder
    class of tfds's own catalog that happens to share the name (``fractal20220817_data``, ``kuka``, ... are in the
    catalog with features that need not match the files). Raises :class:`DatasetNotFoundError` naming ``data_dir``
    and what it holds.
    """
    data_dir = os.fspath(data_dir)
    base, _, version = name.partition(":")
    dataset_dir = os.path.join(data_dir, base)
    versions = _prepared_versions(dataset_dir)
    if version and version not in versions:
        versions = []
    if not versions:
        wanted = f"{base!r} version {version}" if version else repr(base)
        raise DatasetNotFoundError(
            f"RLDS dataset {wanted} not found in data_dir {data_dir!r} (expected {dataset_dir}/<version>/"
            f"dataset_info.json); {describe_data_dir(data_dir)}"
        )
    return tfds.builder_from_directory(os.path.join(dataset_dir, version or versions[-1]))


def select_split(builder: tfds.core.DatasetBuilder, train: bool, rank: int = 0, world_size: int = 1) -> Any:
    """The split to read: ``train`` / ``val`` when both exist, else ``train[:95%]`` / ``train[95%:]``.

    With ``world_size > 1`` the split is cut into ``world_size`` disjoint, contiguous, nearly equal parts by
    episode (``tfds.even_splits``) and ``rank`` gets its own part, so two ranks never read the same episode.
    """
    splits = builder.info.splits
    name = builder.info.name
    if "train" not in splits:
        raise ValueError(f"dataset {name!r} has no 'train' split; it has {list(splits.keys())}")
    if "val" in splits:
        base = "train" if train else "val"
    else:
        base = "train[:95%]" if train else "train[95%:]"
    if not 0 <= rank < world_size:
        raise ValueError(f"rank must lie in [0, world_size={world_size}), got {rank}")
    split = tfds.even_splits(base, n=world_size)[rank] if world_size > 1 else base
    n = splits[split].num_examples
    if n == 0:
        raise ValueError(
            f"dataset {name!r}: split {base!r} has {splits[base].num_examples} episodes, which leaves none for rank "
            f"{rank} of {world_size}" if world_size > 1 else f"dataset {name!r}: split {base!r} holds no episodes"
        )
    return split


def num_episodes(builder: tfds.core.DatasetBuilder, split: Any) -> int:
    """Number of episodes in ``split`` (from the dataset info; no read)."""
    return int(builder.info.splits[split].num_examples)


def read_raw_trajectories(
    builder: tfds.core.DatasetBuilder,
    split: Any,
    *,
    shuffle: bool,
    seed: int,
    num_parallel_reads: int = 1,
    file_cycle_length: int = 16,
) -> tf.data.Dataset:
    """Episodes of ``split`` as raw trajectories (stacked steps + ``episode_metadata``), frames still encoded.

    ``shuffle`` shuffles the file order with ``seed`` (a fixed seed gives a fixed order, every epoch included).
    Episodes of ``file_cycle_length`` files are interleaved; ``num_parallel_reads`` files are read at once, which
    (with deterministic ordering) changes the speed but not the order. tfds's auto-cache is off: it would keep a
    small dataset's whole content in memory.
    """
    read_config = tfds.ReadConfig(
        try_autocache=False,
        shuffle_seed=int(seed) if shuffle else None,
        interleave_cycle_length=max(1, int(file_cycle_length)),
        num_parallel_calls_for_interleave_files=max(1, min(int(num_parallel_reads), int(file_cycle_length))),
        enable_ordering_guard=False,
    )
    ds = builder.as_dataset(
        split=split,
        decoders={"steps": tfds.decode.SkipDecoding()},
        shuffle_files=shuffle,
        read_config=read_config,
    )

    def to_trajectory(episode: Mapping[str, Any]) -> Trajectory:
        traj = dict(episode["steps"])
        traj["episode_metadata"] = dict(episode.get("episode_metadata", {}))
        return traj

    return ds.map(graph_fn(to_trajectory), num_parallel_calls=max(1, int(num_parallel_reads)), deterministic=True)


# --------------------------------------------------------------------------------------------------------------
# Standardization to the common schema
# --------------------------------------------------------------------------------------------------------------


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


def read_standardized_trajectories(
    builder: tfds.core.DatasetBuilder,
    split: Any,
    name: str,
    config: Mapping[str, Any],
    transform: Optional[Callable[[Trajectory], Trajectory]],
    *,
    shuffle: bool,
    seed: int,
    skip_unlabeled: bool = True,
    num_parallel_reads: int = 1,
    num_parallel_calls: int = 1,
) -> tf.data.Dataset:
    """Trajectories in the common schema, with the config's trajectory-level filters applied.

    Applied in order: the standardization transform, :func:`restructure_trajectory`, ``drop_first_transition``
    (config key, Bridge), ``filter_noops`` (config key, LIBERO-style; ``noop_threshold`` tunes it), dropping empty
    trajectories, and (with ``skip_unlabeled``) dropping trajectories without a language instruction. The statistics
    and the training stream both read through here, so they see the same transitions.
    """
    ds = read_raw_trajectories(builder, split, shuffle=shuffle, seed=seed, num_parallel_reads=num_parallel_reads)
    return standardize_trajectories(ds, name, config, transform, skip_unlabeled=skip_unlabeled,
                                    num_parallel_calls=num_parallel_calls)


def standardize_trajectories(
    ds: tf.data.Dataset,
    name: str,
    config: Mapping[str, Any],
    transform: Optional[Callable[[Trajectory], Trajectory]],
    *,
    skip_unlabeled: bool = True,
    num_parallel_calls: int = 1,
) -> tf.data.Dataset:
    """Raw trajectories (of any format's reader) -> the common schema with the config's filters, in the order
    :func:`read_standardized_trajectories` documents."""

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
