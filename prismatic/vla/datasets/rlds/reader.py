"""Read an RLDS dataset with tensorflow-datasets: the ``rlds`` format of the pipeline (:class:`RLDSSource`).

An RLDS episode is ``{"steps": <per-step features>, "episode_metadata": {...}}``. It is read with
``SkipDecoding`` on the steps, so every per-step feature arrives stacked along time and camera frames stay encoded
(PNG / JPEG bytes, ``tf.string [T]``): they are decoded only after shuffling (see ``obs_transforms``), which keeps
shuffle buffers small. The raw trajectory handed to the dataset's standardization transform is the stacked steps
dict plus ``traj["episode_metadata"]`` (the episode-level features, not broadcast along time); the common schema
it is then mapped to is :mod:`prismatic.vla.datasets.pipeline.schema`'s.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any, Callable, Mapping, Optional

import tensorflow_datasets as tfds

from prismatic.vla.datasets.pipeline.schema import Trajectory
from prismatic.vla.datasets.pipeline.tf_setup import graph_fn, tf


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
# The pipeline's EpisodeSource (prismatic.vla.datasets.pipeline.formats)
# --------------------------------------------------------------------------------------------------------------


def data_fingerprint(builder: tfds.core.DatasetBuilder) -> dict[str, Any]:
    """What identifies the data on disk: name, version, split sizes and the data files (names + sizes)."""
    info = builder.info
    files = []
    data_dir = os.fspath(builder.data_dir)
    for entry in sorted(tf.io.gfile.listdir(data_dir)):
        path = os.path.join(data_dir, entry)
        if tf.io.gfile.isdir(path) or entry.endswith(".json"):
            continue
        files.append([entry, int(tf.io.gfile.stat(path).length)])
    return {
        "name": info.name,
        "version": str(info.version),
        "splits": {k: [int(v.num_examples), int(v.num_bytes)] for k, v in sorted(info.splits.items())},
        "files": files,
    }


@dataclasses.dataclass(frozen=True)
class RLDSSource:
    """One prepared RLDS dataset (its tfds builder) as the pipeline reads it."""

    builder: tfds.core.DatasetBuilder

    def select_split(self, train: bool, rank: int = 0, world_size: int = 1) -> Any:
        return select_split(self.builder, train, rank, world_size)

    def all_episodes(self) -> str:
        return "all"

    def num_episodes(self, split: Any) -> int:
        if split == "all":
            return sum(int(s.num_examples) for s in self.builder.info.splits.values())
        return num_episodes(self.builder, split)

    def read_raw_trajectories(self, split: Any, *, shuffle: bool, seed: int, num_parallel_reads: int = 1,
                              decode_images: bool = True) -> tf.data.Dataset:
        del decode_images  # frames stay encoded until after the shuffle buffer either way
        return read_raw_trajectories(self.builder, split, shuffle=shuffle, seed=seed,
                                     num_parallel_reads=num_parallel_reads)

    def fingerprint(self) -> dict[str, Any]:
        return data_fingerprint(self.builder)

    def stored_statistics(self, name: str, config: Mapping[str, Any],
                          transform: Optional[Callable[..., Any]]) -> Optional[dict[str, Any]]:
        return None  # an RLDS dataset ships no statistics of ours

    def frame_sizes(self) -> dict[str, tuple[int, int]]:
        observation = self.builder.info.features["steps"]["observation"]
        if not isinstance(observation, tfds.features.FeaturesDict):
            return {}
        return {key: (int(f.shape[0]), int(f.shape[1])) for key, f in observation.items()
                if isinstance(f, tfds.features.Image) and None not in f.shape[:2]}


def open_source(name: str, data_dir: str | os.PathLike, config: Mapping[str, Any]) -> RLDSSource:
    """The ``rlds`` format's opener: ``data_dir/name/<version>`` (``name:1.0.0`` picks the version)."""
    del config
    return RLDSSource(load_builder(name, data_dir))
