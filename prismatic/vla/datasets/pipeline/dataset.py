"""Build the tf.data pipeline: one RLDS dataset (:func:`make_dataset_from_rlds`) or a weighted mixture
(:func:`make_interleaved_dataset`) as an (infinite, for training) stream of frames.

Stages, per dataset: read episodes (parallel file reads, file order shuffled by seed) -> standardize to the common
schema -> trajectory filters -> normalize with cached statistics -> repeat (training) -> windows (history + action
chunk) -> frames. Then, across datasets: weighted sampling (weight = mixture weight x num_transitions, normalized)
-> frame shuffle buffer -> per-sample augmentation seed -> [skip, to resume] -> decode + resize (+ augment) ->
prefetch.

Properties the training loop relies on:

* **Fixed seed, fixed stream.** Every random op has an explicit seed derived from ``(seed, rank, dataset index)``
  and the pipeline runs with ``deterministic`` ordering, so the same arguments give the same frames in the same
  order, pixels included; thread counts and prefetch sizes change the speed, not the stream.
* **Disjoint ranks.** Each ``torch.distributed`` rank reads its own contiguous slice of every dataset's episodes
  (``tfds.even_splits``), so two ranks never see the same frame.
* **Resumable.** ``skip_samples=N`` reproduces the uninterrupted stream from sample N on; the skip happens before
  decoding, so skipped frames cost a read but no JPEG decode or augmentation. ``redeal`` restarts the stream of a
  run resumed on another number of ranks from its rank-independent position
  (:mod:`prismatic.vla.datasets.stream_position`): reseeded, each dataset at its epoch, interleaved by the mixture's
  weights deterministically.
* **Bounded memory.** Nothing is cached; every buffer (shuffle, prefetch, parallelism) has an explicit size;
  frames stay encoded until after the shuffle buffer, which therefore costs about ``shuffle_buffer_size`` x (encoded
  frame bytes x cameras). tf.data autotuning is off by default (it can grow buffers); ``ram_budget_gb`` caps it
  when it is on.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from typing import Any, Callable, Mapping, Optional, Sequence

import numpy as np

from prismatic.vla.datasets.oxe import registry
from prismatic.vla.datasets.pipeline import obs_transforms, statistics, traj_transforms
from prismatic.vla.datasets.pipeline.config import DataConfig
from prismatic.vla.datasets.pipeline.formats import open_source
from prismatic.vla.datasets.pipeline.schema import CAMERAS, read_standardized_trajectories
from prismatic.vla.datasets.pipeline.tf_setup import graph_fn, tf
from prismatic.vla.datasets.statistics_file import load_dataset_statistics
from prismatic.vla.datasets.stream_position import Redeal
from prismatic.vla.normalization import NormalizationType

_log = logging.getLogger(__name__)

Mixture = Sequence[tuple[str, float]]


def derive_seed(*parts: int) -> int:
    """A 31-bit seed determined by ``parts`` (so per-rank / per-dataset seeds never collide by accident)."""
    return int(np.random.SeedSequence([int(p) & 0xFFFFFFFF for p in parts]).generate_state(1)[0] & 0x7FFFFFFF)


def allocate_threads(total: int, weights: Sequence[float]) -> list[int]:
    """Split ``total`` threads across datasets in proportion to ``weights``, at least one each."""
    n = len(weights)
    if n == 0:
        return []
    w = np.asarray(weights, dtype=np.float64)
    w = w / w.sum() if w.sum() > 0 else np.full(n, 1.0 / n)
    spare = max(int(total) - n, 0)
    out = np.ones(n, dtype=np.int64) + np.floor(w * spare).astype(np.int64)
    leftover = int(total) - int(out.sum())
    for i in np.argsort(-(w * spare - np.floor(w * spare)))[: max(leftover, 0)]:
        out[i] += 1
    return out.tolist()


def _resolve_statistics(
    dataset_statistics: Optional[Mapping[str, Any] | str | os.PathLike], name: str
) -> Optional[dict[str, Any]]:
    if dataset_statistics is None:
        return None
    if not isinstance(dataset_statistics, Mapping):
        dataset_statistics = load_dataset_statistics(dataset_statistics)
    return dict(dataset_statistics[name]) if name in dataset_statistics else None


def make_dataset_from_rlds(
    name: str,
    data_dir: str | os.PathLike,
    *,
    train: bool = True,
    config: Optional[Mapping[str, Any]] = None,
    transform: Optional[Callable[[dict[str, Any]], dict[str, Any]]] = None,
    shuffle: bool = True,
    seed: int = 0,
    rank: int = 0,
    world_size: int = 1,
    dataset_statistics: Optional[Mapping[str, Any] | str | os.PathLike] = None,
    statistics_cache_dir: Optional[str | os.PathLike] = None,
    action_normalization_type: NormalizationType | str = NormalizationType.BOUNDS_Q99,
    normalize_proprio: bool = True,
    skip_unlabeled: bool = True,
    num_parallel_reads: int = 1,
    num_parallel_calls: int = 1,
) -> tuple[tf.data.Dataset, dict[str, Any]]:
    """Normalized trajectories of one dataset, in any format its config names (common schema), and its statistics.

    ``config`` / ``transform`` default to the registry's entries for ``name`` (``name:1.2.0`` pins a version).
    ``dataset_statistics`` (a dict ``{name: stats}`` or a ``dataset_statistics.json``) overrides the computed
    statistics, e.g. to keep a pretrained model's normalization when fine-tuning.
    """
    base_name = name.partition(":")[0]
    if config is None:
        config = registry.get_dataset_config(base_name)
    if transform is None:
        transform = registry.OXE_STANDARDIZATION_TRANSFORMS.get(base_name)
    source = open_source(name, data_dir, config)
    stats = _resolve_statistics(dataset_statistics, base_name)
    if stats is None:
        stats = statistics.get_dataset_statistics(
            source,
            base_name,
            config,
            transform,
            skip_unlabeled=skip_unlabeled,
            cache_dir=statistics_cache_dir,
            num_parallel_reads=num_parallel_reads,
            num_parallel_calls=num_parallel_calls,
        )
    split = source.select_split(train, rank, world_size)
    ds = read_standardized_trajectories(
        source,
        split,
        base_name,
        config,
        transform,
        shuffle=shuffle,
        seed=seed,
        skip_unlabeled=skip_unlabeled,
        num_parallel_reads=num_parallel_reads,
        num_parallel_calls=num_parallel_calls,
    )
    ds = ds.map(
        graph_fn(lambda t: statistics.normalize_trajectory(t, stats, action_normalization_type, normalize_proprio)),
        num_parallel_calls=max(1, num_parallel_calls),
        deterministic=True,
    )
    return ds, stats


def _rotation_flags(config: Mapping[str, Any]) -> dict[str, bool]:
    """``rotate_images_180``: True (every camera) or a list of cameras ("primary", "wrist", ...)."""
    value = config.get("rotate_images_180", False)
    if isinstance(value, bool):
        cams = CAMERAS if value else ()
    else:
        cams = tuple(value)
        bad = set(cams) - set(CAMERAS)
        if bad:
            raise ValueError(f"rotate_images_180 names unknown cameras {sorted(bad)}; use {list(CAMERAS)}")
    return {f"image_{c}": c in cams for c in CAMERAS}


def apply_frame_transforms(
    frames: tf.data.Dataset,
    *,
    image_size: Sequence[int],
    image_aug: bool,
    augment_kwargs: Optional[Mapping[str, Any]] = None,
    num_parallel_calls: int = 1,
) -> tf.data.Dataset:
    """Decode + resize (+ rotate, + augment) every frame; consumes the helper keys the pipeline added."""

    def transform(frame: dict[str, Any]) -> dict[str, Any]:
        frame = dict(frame)
        rotate = frame.pop("image_rotate_180")
        seed = frame.pop("aug_seed")
        obs = obs_transforms.decode_and_resize(frame["observation"], image_size, rotate)
        if image_aug:
            obs = obs_transforms.augment_observation(obs, seed, augment_kwargs)
        frame["observation"] = obs
        return frame

    return frames.map(graph_fn(transform), num_parallel_calls=max(1, num_parallel_calls), deterministic=True)


def resolve_mixture(mixture: str | Mixture) -> list[tuple[str, float]]:
    """A mixture name, a dataset name or a ``(dataset, weight)`` list -> the list, zero weights dropped."""
    if isinstance(mixture, str):
        mixture = registry.get_mixture(mixture)
    resolved = [(str(n), float(w)) for n, w in mixture if float(w) > 0]
    if not resolved:
        raise ValueError("the data mixture has no dataset with a positive weight")
    names = [n for n, _ in resolved]
    if len(set(names)) != len(names):
        raise ValueError(f"the data mixture names a dataset twice: {names}")
    return resolved


def mixture_statistics(
    mixture: str | Mixture,
    data_dir: str | os.PathLike,
    *,
    dataset_statistics: Optional[Mapping[str, Any] | str | os.PathLike] = None,
    statistics_cache_dir: Optional[str | os.PathLike] = None,
    skip_unlabeled: bool = True,
    num_parallel_reads: int = 1,
) -> tuple[dict[str, dict[str, Any]], dict[str, float]]:
    """Every dataset's statistics (given, cached or computed) and its sampling probability
    (mixture weight x ``num_transitions``, normalized), without building the pipeline."""
    resolved = resolve_mixture(mixture)
    all_stats: dict[str, dict[str, Any]] = {}
    for name, _ in resolved:
        base_name = name.partition(":")[0]
        stats = _resolve_statistics(dataset_statistics, base_name)
        if stats is None:
            config = registry.get_dataset_config(base_name)
            stats = statistics.get_dataset_statistics(
                open_source(name, data_dir, config),
                base_name,
                config,
                registry.OXE_STANDARDIZATION_TRANSFORMS.get(base_name),
                skip_unlabeled=skip_unlabeled,
                cache_dir=statistics_cache_dir,
                num_parallel_reads=num_parallel_reads,
            )
        all_stats[base_name] = stats
    mass = np.asarray([w * float(all_stats[n.partition(":")[0]]["num_transitions"]) for n, w in resolved])
    probs = mass / mass.sum()
    return all_stats, {n.partition(":")[0]: float(p) for (n, _), p in zip(resolved, probs)}


def recorded_frame_sizes(mixture: str | Mixture, data_dir: str | os.PathLike,
                         cameras: Sequence[str]) -> dict[str, Optional[tuple[int, int]]]:
    """Each camera view's ``(H, W)`` as the mixture's data stores it (before the pipeline's resize), None where a
    dataset's format does not declare it or the datasets disagree. A policy evaluated in a simulator renders at
    this size, so its frames are the ones it was trained on (the LIBERO harness reads it from the checkpoint)."""
    sizes: dict[str, Optional[tuple[int, int]]] = {}
    for k, (name, _) in enumerate(resolve_mixture(mixture)):
        config = registry.get_dataset_config(name.partition(":")[0])
        declared = open_source(name, data_dir, config).frame_sizes()
        for cam in cameras:
            size = declared.get(config["image_obs_keys"].get(cam) or "")
            sizes[cam] = size if k == 0 or sizes.get(cam) == size else None
    return sizes


def select_cameras(traj: dict[str, Any], cameras: Sequence[str]) -> dict[str, Any]:
    """Drop the ``image_*`` entries (and their pad masks) of cameras not in ``cameras``."""
    drop = {f"image_{c}" for c in CAMERAS} - {f"image_{c}" for c in cameras}
    obs = {k: v for k, v in traj["observation"].items() if k not in drop}
    obs["pad_mask_dict"] = {k: v for k, v in traj["observation"]["pad_mask_dict"].items() if k not in drop}
    return {**traj, "observation": obs}


def balanced_choice_dataset(probs: Sequence[float], credits: Sequence[float]) -> tf.data.Dataset:
    """The TF version of :func:`~prismatic.vla.datasets.stream_position.balanced_choices`: an endless stream of
    dataset indices (int64), each the dataset furthest behind its share."""
    p = tf.constant(np.asarray(probs, dtype=np.float64))

    def draw(e: Any, _: Any) -> tuple[Any, Any]:
        e = e + p
        d = tf.argmax(e, output_type=tf.int64)
        return e - tf.one_hot(d, len(probs), dtype=tf.float64), d

    start = tf.constant(np.asarray(credits, dtype=np.float64))
    return tf.data.Dataset.from_tensors(tf.constant(0, tf.int64)).repeat().scan(start, draw)


def _balanced_mixture(frame_streams: list[tf.data.Dataset], probs: Sequence[float], credits: Sequence[float],
                      shuffle_buffer_size: int, seed: int, rank: int) -> tf.data.Dataset:
    """A re-dealt stream's mixture: every dataset shuffled on its own (buffers split by weight, the same memory
    as one shared buffer), then interleaved deterministically, so what the trainer consumes follows the weights."""
    shuffled = []
    for i, (frames, p) in enumerate(zip(frame_streams, probs)):
        size = max(1, int(round(shuffle_buffer_size * p)))
        shuffled.append(frames.shuffle(size, seed=derive_seed(seed, rank, 2, i), reshuffle_each_iteration=False)
                        if size > 1 else frames)
    return tf.data.Dataset.choose_from_datasets(shuffled, balanced_choice_dataset(probs, credits),
                                                stop_on_empty_dataset=False)


@dataclasses.dataclass
class MixtureDataset:
    """What :func:`make_interleaved_dataset` returns."""

    dataset: tf.data.Dataset  # frames, see make_interleaved_dataset
    statistics: dict[str, dict[str, Any]]  # dataset name -> SPEC §3 statistics
    sample_weights: dict[str, float]  # dataset name -> probability that a frame comes from it
    num_transitions: int  # transitions across the mixture (all splits; an epoch-size estimate)


def make_interleaved_dataset(
    mixture: str | Mixture | DataConfig,
    data_dir: str | os.PathLike,
    *,
    rank: int = 0,
    world_size: int = 1,
    skip_samples: int = 0,
    redeal: Optional[Redeal] = None,
    dataset_statistics: Optional[Mapping[str, Any] | str | os.PathLike] = None,
    statistics_cache_dir: Optional[str | os.PathLike] = None,
    **settings: Any,
) -> MixtureDataset:
    """A weighted, shuffled stream of frames from a mixture: a :class:`DataConfig`, or its ``data_mix`` (a
    registered mixture name, one dataset name, or a list of ``(dataset, weight)``) with its other fields as
    keyword ``settings``.

    Each element::

        observation: image_primary / image_secondary / image_wrist uint8 [W, h, w, 3], proprio float32 [W, P],
                     timestep int32 [W], pad_mask bool [W], pad_mask_dict {image_*: bool [W]}
        action: float32 [W + F, A] (normalized; index W - 1 is the current step), action_pad_mask bool [W + F]
        language_instruction: tf.string, dataset_name: tf.string

    with ``W = window_size`` and ``F = future_action_window_size`` (the config's fields). Training streams repeat
    forever and are shuffled; with ``train=False`` every dataset's val split is read once, in order, without
    augmentation. The thread counts are totals, split across datasets by weight; they change the speed, never the
    stream (frames of ``trajectory_cycle_length`` trajectories per dataset are interleaved before the shuffle
    buffer, whatever the thread counts). Only the ``camera_views`` cameras are kept; the others are dropped before
    the shuffle buffer, so they cost neither memory nor decoding. ``redeal`` (training only) re-deals the stream of a run resumed on another number of ranks.
    """
    cfg = mixture if isinstance(mixture, DataConfig) else DataConfig.from_kwargs(mixture, **settings)
    if isinstance(mixture, DataConfig) and settings:
        raise TypeError(f"pass the settings in the DataConfig, not beside it: {sorted(settings)}")
    train, seed = cfg.train, cfg.seed
    window_size, future_action_window_size = cfg.window_size, cfg.future_action_window_size
    skip_unlabeled, shuffle_buffer_size = cfg.skip_unlabeled, cfg.shuffle_buffer_size
    traj_read_threads, traj_transform_threads = cfg.traj_read_threads, cfg.traj_transform_threads
    if redeal is not None:
        if not train:
            raise ValueError("redeal applies to training streams only")
        seed = derive_seed(seed, redeal.generation, redeal.seed_key)  # every seed below follows the recorded position
    cameras = cfg.camera_views
    unknown_cams = set(cameras) - set(CAMERAS)
    if unknown_cams or not cameras:
        raise ValueError(f"camera_views must name some of {list(CAMERAS)}, got {list(cameras)}")
    mixture = resolve_mixture(cfg.data_mix)
    all_stats, sample_weights = mixture_statistics(
        mixture,
        data_dir,
        dataset_statistics=dataset_statistics,
        statistics_cache_dir=statistics_cache_dir,
        skip_unlabeled=skip_unlabeled,
        num_parallel_reads=max(1, traj_read_threads),
    )
    weights = [w for _, w in mixture]
    read_threads = allocate_threads(traj_read_threads, weights)
    transform_threads = allocate_threads(traj_transform_threads, weights)

    frame_streams = []
    for i, (name, _) in enumerate(mixture):
        base_name = name.partition(":")[0]
        config = registry.get_dataset_config(base_name)
        ds, stats = make_dataset_from_rlds(
            name,
            data_dir,
            train=train,
            config=config,
            shuffle=train,
            seed=derive_seed(seed, rank, i, 0),
            rank=rank,
            world_size=world_size,
            dataset_statistics=all_stats,
            action_normalization_type=cfg.action_normalization_type,
            skip_unlabeled=skip_unlabeled,
            num_parallel_reads=read_threads[i],
            num_parallel_calls=transform_threads[i],
        )
        if train:
            ds = ds.repeat()
        ds = ds.map(
            graph_fn(
                lambda t: traj_transforms.chunk_act_obs(
                    select_cameras(t, cameras), window_size, future_action_window_size
                )
            ),
            num_parallel_calls=transform_threads[i],
            deterministic=True,
        )
        frames = traj_transforms.flatten_to_frames(
            ds, cycle_length=cfg.trajectory_cycle_length, num_parallel_calls=transform_threads[i]
        )
        flags = _rotation_flags(config)
        frames = frames.map(
            graph_fn(lambda f, flags=flags: {**f, "image_rotate_180": {k: tf.constant(v) for k, v in flags.items()}})
        )
        if redeal is not None and redeal.skips[i]:
            frames = frames.skip(int(redeal.skips[i]))  # this rank's share of the job's position in the dataset
        frame_streams.append(frames)

    probs = [sample_weights[n.partition(":")[0]] for n, _ in mixture]
    _log.info("mixture sampling weights: %s", sample_weights)

    if redeal is not None:
        ds = _balanced_mixture(frame_streams, probs, redeal.credits, int(shuffle_buffer_size), seed, rank)
    elif len(frame_streams) == 1:
        ds = frame_streams[0]
    else:
        ds = tf.data.Dataset.sample_from_datasets(
            frame_streams, weights=probs, seed=derive_seed(seed, rank, 1), stop_on_empty_dataset=False
        )
    if train and shuffle_buffer_size > 1 and redeal is None:
        ds = ds.shuffle(int(shuffle_buffer_size), seed=derive_seed(seed, rank, 2), reshuffle_each_iteration=False)

    # One augmentation seed per sample, attached before the skip so a resumed stream gets the same seeds.
    aug_seeds = tf.data.Dataset.random(seed=derive_seed(seed, rank, 3))
    seed_b = derive_seed(seed, rank, 4)
    ds = tf.data.Dataset.zip((ds, aug_seeds)).map(
        graph_fn(lambda f, r: {**f, "aug_seed": tf.stack([r, tf.constant(seed_b, tf.int64)])})
    )
    if skip_samples:
        ds = ds.skip(int(skip_samples))
    ds = apply_frame_transforms(
        ds,
        image_size=cfg.resize_resolution,
        image_aug=cfg.image_aug and train,
        augment_kwargs=cfg.augment_kwargs,
        num_parallel_calls=cfg.frame_transform_threads,
    )
    if cfg.prefetch > 0:
        ds = ds.prefetch(int(cfg.prefetch))

    options = tf.data.Options()
    options.deterministic = True
    options.autotune.enabled = bool(cfg.autotune)
    if cfg.ram_budget_gb is not None:
        options.autotune.ram_budget = int(cfg.ram_budget_gb * (1 << 30))
    ds = ds.with_options(options)
    total = sum(int(st["num_transitions"]) for st in all_stats.values())
    return MixtureDataset(ds, all_stats, sample_weights, total)
