"""Read a LeRobot dataset as raw trajectories for the shared pipeline (the same raw form the RLDS reader produces).

A dataset config with ``"format": "lerobot"`` (see :mod:`prismatic.vla.datasets.lerobot.config`) names the folder
(``lerobot_root``, absolute or relative to the data root; default ``<data root>/<dataset name>``) or a hub id
(``repo_id``, resolved offline from the local caches), the camera features (``image_obs_keys``), the state
features (``state_obs_keys``) and the action features (``action_keys``, default ``["action"]``).

The *raw trajectory* of one episode, handed to the dataset's standardization transform like an RLDS one::

    observation:  {feature: [T, ...]} for every ``observation.*`` feature, under its full LeRobot name
                  (cameras named in the config: tf.string [T], PNG-encoded frames; other cameras are not read)
    action:       float32 [T, A], the config's action_keys concatenated
    <feature>:    [T, ...] every other feature, under its name (e.g. ``next.reward``)
    language_instruction: tf.string [T] (each frame's task text, from its task_index)
    timestamp, frame_index, index, task_index, episode_index: [T];  is_first, is_last, is_terminal: bool [T]
    episode_metadata: {episode_index: int64, data_file: tf.string} (not along time)

Episodes are read lazily, one per ``tf.numpy_function`` call, ``num_parallel_reads`` at a time: the episode's rows
(only the row groups that hold them) from its data parquet, and each camera's frames from its MP4 (decoded from the
keyframe before the episode's start, encoded frame by frame, so one raw frame at a time is in memory; see
:mod:`.video`) or, for ``image`` features, the PNG / JPEG bytes as stored. The pipeline decodes them after its
shuffle buffer, as it does RLDS frames. Decoded video frames are re-encoded as PNG (``frame_encoding: "png"``, the
default: compact in the shuffle buffer, lossless) or BMP (``"bmp"``: uncompressed, about 13x cheaper to encode at
256 px, ``H x W x 3`` bytes per buffered frame; for small shuffle buffers).

Order and splits follow the RLDS reader: ``train`` / ``val`` from ``info.json``'s ``splits`` when it has both,
else the first 95 % of the episodes / the rest (rounded as tfds rounds ``train[:95%]``); ``world_size`` ranks get
disjoint contiguous parts (as ``tfds.even_splits``); ``shuffle`` shuffles the order of the *data files* with the
seed (the same order every epoch) and interleaves episodes of up to 16 files, 16 at a time, like tfds's file
interleave; a dataset in one data file is read in episode order whatever the seed.
"""

from __future__ import annotations

import dataclasses
import io
import os
from pathlib import Path
from typing import Any, Callable, Mapping, Optional, Sequence

import numpy as np

from prismatic.vla.datasets.lerobot import video
from prismatic.vla.datasets.lerobot.episodes import episode_order, select_split  # noqa: F401 (the reader API)
from prismatic.vla.datasets.lerobot.meta import (
    CAMERA_DTYPES,
    INDEX_COLUMNS,
    EpisodeInfo,
    LeRobotFormatError,
    LeRobotMeta,
    load_meta,
    resolve_repo_id,
)

Trajectory = dict[str, Any]
_NUMERIC = {"float16": np.float32, "float32": np.float32, "float64": np.float64, "int8": np.int8, "int16": np.int16,
            "int32": np.int32, "int64": np.int64, "uint8": np.uint8, "uint16": np.uint16, "uint32": np.uint32,
            "uint64": np.uint64, "bool": np.bool_}


# --------------------------------------------------------------------------------------------------------------
# The source: folder + metadata + config, validated
# --------------------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class LeRobotSource:
    """One LeRobot dataset opened for the pipeline (see :func:`load_source`)."""

    name: str
    meta: LeRobotMeta
    config: Mapping[str, Any]
    cameras: list[str]  # camera features to read (the config's image_obs_keys)
    action_keys: list[str]
    tolerance_s: float = video.DEFAULT_TOLERANCE_S
    video_backend: str = "pyav"
    decoder_threads: int = 1
    frame_encoding: str = "png"

    @property
    def root(self) -> Path:
        return self.meta.root

    # The pipeline's EpisodeSource interface (prismatic.vla.datasets.pipeline.formats).

    def select_split(self, train: bool, rank: int = 0, world_size: int = 1) -> list[int]:
        return select_split(self, train, rank, world_size)

    def all_episodes(self) -> list[int]:
        return list(range(len(self.meta.episodes)))

    def num_episodes(self, split: Sequence[int]) -> int:
        return len(split)

    def read_raw_trajectories(self, split: Sequence[int], *, shuffle: bool, seed: int, num_parallel_reads: int = 1,
                              decode_images: bool = True) -> Any:
        return read_raw_trajectories(self, split, shuffle=shuffle, seed=seed, num_parallel_reads=num_parallel_reads,
                                     decode_images=decode_images)

    def fingerprint(self) -> dict[str, Any]:
        from prismatic.vla.datasets.lerobot.statistics import data_fingerprint

        return data_fingerprint(self)

    def stored_statistics(self, name: str, config: Mapping[str, Any],
                          transform: Optional[Callable[..., Any]]) -> Optional[dict[str, Any]]:
        from prismatic.vla.datasets.lerobot.statistics import stored_statistics

        return stored_statistics(self, name, config, transform)

    def frame_sizes(self) -> dict[str, tuple[int, int]]:
        sizes = {}
        for key in self.meta.camera_keys:
            feature = self.meta.features[key]
            shape, names = list(feature.get("shape") or []), list(feature.get("names") or [])
            if "height" in names and "width" in names and len(names) == len(shape):
                sizes[key] = (int(shape[names.index("height")]), int(shape[names.index("width")]))
            elif len(shape) == 3:  # no axis names: channels are the short axis, first or last
                sizes[key] = (int(shape[1]), int(shape[2])) if shape[0] in (1, 3, 4) else (int(shape[0]), int(shape[1]))
        return sizes


def resolve_root(name: str, data_dir: str | os.PathLike, config: Mapping[str, Any]) -> Path:
    """The dataset folder: ``lerobot_root`` (relative to ``data_dir`` unless absolute), else the local copy of
    ``repo_id``, else ``data_dir/name``."""
    if config.get("lerobot_root"):
        root = Path(os.path.expanduser(os.fspath(config["lerobot_root"])))
        return root if root.is_absolute() else Path(data_dir) / root
    if config.get("repo_id"):
        return resolve_repo_id(config["repo_id"], config.get("revision"), config.get("hub_cache_dir"))
    return Path(data_dir) / name


def _named_features(config: Mapping[str, Any]) -> list[tuple[str, str]]:
    named = [(f"image_obs_keys[{cam!r}]", key) for cam, key in (config.get("image_obs_keys") or {}).items() if key]
    named += [("state_obs_keys", key) for key in config.get("state_obs_keys") or [] if key is not None]
    named += [("action_keys", key) for key in config.get("action_keys") or ["action"]]
    return named


def validate_config(meta: LeRobotMeta, name: str, config: Mapping[str, Any]) -> None:
    """Every feature the config names must be one of the dataset's (``derived_keys`` lists keys the
    standardization transform adds, which are exempt); cameras must be ``video`` / ``image`` features."""
    info_path = meta.root / "meta/info.json"
    derived = set(config.get("derived_keys") or [])
    features = meta.features
    for where, key in _named_features(config):
        if key in derived:
            continue
        if key not in features:
            raise LeRobotFormatError(
                f"dataset {name!r}: {where} names feature {key!r}, which {info_path} does not have. Its features: "
                f"{sorted(k for k in features if k not in INDEX_COLUMNS)}. Fix the dataset config (or list the key "
                "in derived_keys if the standardization transform adds it)"
            )
        if where.startswith("image_obs_keys") and features[key].get("dtype") not in CAMERA_DTYPES:
            raise LeRobotFormatError(f"dataset {name!r}: {where} = {key!r} is a {features[key].get('dtype')!r} "
                                     f"feature in {info_path}, not a camera; cameras: {meta.camera_keys}")
        if not where.startswith("image_obs_keys") and features[key].get("dtype") in CAMERA_DTYPES:
            raise LeRobotFormatError(f"dataset {name!r}: {where} names camera {key!r}; name it in image_obs_keys")


def load_source(name: str, data_dir: str | os.PathLike, config: Mapping[str, Any], check_videos: bool = True
                ) -> LeRobotSource:
    """Open dataset ``name``: find its folder, parse and check its metadata against ``config`` and (with
    ``check_videos``) that the named cameras' videos can be decoded. Raises :class:`LeRobotFormatError` /
    :class:`~.video.VideoCodecError` naming the file and the fix."""
    root = resolve_root(name, data_dir, config)
    meta = load_meta(root)
    validate_config(meta, name, config)
    derived = set(config.get("derived_keys") or [])
    cameras = [k for k in (config.get("image_obs_keys") or {}).values() if k and k not in derived]
    source = LeRobotSource(
        name=name,
        meta=meta,
        config=config,
        cameras=list(dict.fromkeys(cameras)),
        action_keys=[k for k in config.get("action_keys") or ["action"] if k not in derived],
        tolerance_s=float(config.get("tolerance_s", video.DEFAULT_TOLERANCE_S)),
        video_backend=str(config.get("video_backend", "pyav")),
        decoder_threads=int(config.get("decoder_threads", 1)),
        frame_encoding=str(config.get("frame_encoding", "png")).lower(),
    )
    if source.frame_encoding not in ENCODERS:
        raise ValueError(f"dataset {name!r}: frame_encoding must be one of {sorted(ENCODERS)}, got "
                         f"{source.frame_encoding!r}")
    if check_videos:
        first = meta.episodes[0]
        for cam in source.cameras:
            if meta.features[cam].get("dtype") == "video" and source.video_backend == "pyav":
                video.check_decodable(root / first.videos[cam].path)
    return source


# Splits and order: prismatic.vla.datasets.lerobot.episodes (select_split, episode_order)


# --------------------------------------------------------------------------------------------------------------
# One episode, in numpy
# --------------------------------------------------------------------------------------------------------------


def _flatten_list_array(arr: Any) -> Any:
    import pyarrow as pa

    while pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type) or pa.types.is_fixed_size_list(arr.type):
        arr = arr.flatten()
    return arr


def column_to_numpy(column: Any, feature: Mapping[str, Any], length: int, where: str) -> np.ndarray:
    """A numeric / string parquet column -> ``[T, *shape]`` (fixed-size and plain lists both accepted)."""
    import pyarrow as pa

    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    dtype = feature.get("dtype", "float32")
    shape = tuple(int(s) for s in feature.get("shape") or (1,))
    if dtype == "string":
        return np.asarray([(v or "").encode() if isinstance(v, str) else (v or b"") for v in arr.to_pylist()],
                          dtype=object).reshape((length,))
    if arr.null_count:
        raise LeRobotFormatError(f"{where}: feature has {arr.null_count} null values")
    values = _flatten_list_array(arr)
    if values.null_count:
        raise LeRobotFormatError(f"{where}: feature has null entries inside its vectors")
    out = values.to_numpy(zero_copy_only=False)
    np_dtype = _NUMERIC.get(dtype)
    if np_dtype is None:
        raise LeRobotFormatError(f"{where}: unsupported feature dtype {dtype!r}")
    if out.size != length * int(np.prod(shape)):
        raise LeRobotFormatError(f"{where}: {out.size} values for {length} frames of shape {list(shape)} "
                                 "(info.json's shape disagrees with the data)")
    return out.astype(np_dtype, copy=False).reshape((length, *shape))


def _read_rows(root: Path, episode: EpisodeInfo, columns: list[str], optional: Sequence[str] = ()) -> Any:
    """The episode's rows of ``columns`` (and of those ``optional`` columns the file has) from its data file, only
    the row groups that hold them."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    path = root / episode.data_file
    try:
        pf = pq.ParquetFile(path)
    except Exception as e:  # noqa: BLE001
        raise LeRobotFormatError(f"{path}: cannot read the parquet file ({e}); re-download it") from e
    names = set(pf.schema_arrow.names)
    missing = [c for c in columns if c not in names]
    if missing:
        raise LeRobotFormatError(f"{path}: lacks the columns {missing} that info.json lists as features")
    columns = list(dict.fromkeys(list(columns) + [c for c in optional if c in names]))
    start, stop = episode.row_offset, episode.row_offset + episode.length
    groups, first_row, row = [], None, 0
    for g in range(pf.metadata.num_row_groups):
        n = pf.metadata.row_group(g).num_rows
        if row < stop and row + n > start:
            groups.append(g)
            first_row = row if first_row is None else first_row
        row += n
    table = None
    if groups and row >= stop:
        table = pf.read_row_groups(groups, columns=columns + ["episode_index"]).slice(start - first_row,
                                                                                      episode.length)
    if table is None or table.num_rows != episode.length or not pc.all(
        pc.equal(table.column("episode_index"), episode.index)
    ).as_py():
        # The rows are not where the metadata says: select them by episode_index instead.
        table = pq.read_table(path, columns=columns + ["episode_index"], filters=[("episode_index", "=", episode.index)])
        if table.num_rows != episode.length:
            raise LeRobotFormatError(f"{path}: episode {episode.index} has {table.num_rows} frame rows but the episode "
                                     f"metadata says {episode.length}; the metadata and the data disagree")
    return table


def _png(frame: np.ndarray) -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(frame).save(buffer, format="PNG", compress_level=1)
    return buffer.getvalue()


def _bmp(frame: np.ndarray) -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(frame).save(buffer, format="BMP")
    return buffer.getvalue()


#: frame encodings for the pipeline (tf.io.decode_image reads both, losslessly)
ENCODERS = {"png": _png, "bmp": _bmp}


def read_episode(
    source: LeRobotSource,
    episode: EpisodeInfo,
    *,
    cameras: Optional[Sequence[str]] = None,
    image_format: str = "png",
    decode_stats: Optional[video.DecodeStats] = None,
) -> dict[str, Any]:
    """One episode's features as numpy arrays ``{feature: [T, ...]}`` plus ``language_instruction``.

    ``cameras`` (default: the source's) are returned as encoded frames (``image_format="png"`` or ``"bmp"``:
    object arrays of bytes; ``image`` features keep their stored PNG / JPEG bytes), as uint8 ``[T, H, W, 3]``
    (``"array"``), or as empty strings (``"none"``, nothing decoded: what the statistics pass reads).
    """
    meta = source.meta
    root = meta.root
    cameras = list(source.cameras if cameras is None else cameras)
    features = meta.features
    numeric = [k for k, f in features.items() if f.get("dtype") not in CAMERA_DTYPES and k not in INDEX_COLUMNS]
    images = [k for k in cameras if features[k].get("dtype") == "image"]
    table = _read_rows(root, episode, list(dict.fromkeys(numeric + images)),
                       optional=("timestamp", "frame_index", "index", "task_index"))
    T = episode.length
    where = f"{root / episode.data_file}, episode {episode.index}"
    out: dict[str, Any] = {}
    for k in numeric:
        out[k] = column_to_numpy(table.column(k), features[k], T, f"{where}, feature {k!r}")
    if "timestamp" in table.column_names:
        timestamps = table.column("timestamp").to_numpy().astype(np.float64)
    else:
        timestamps = np.arange(T, dtype=np.float64) / meta.fps
    out["timestamp"] = timestamps.astype(np.float32)
    for k, default in (("frame_index", np.arange(T)), ("index", episode.from_index + np.arange(T))):
        out[k] = table.column(k).to_numpy().astype(np.int64) if k in table.column_names else default.astype(np.int64)
    if "task_index" in table.column_names:
        task_index = table.column("task_index").to_numpy().astype(np.int64)
        unknown = sorted(set(task_index.tolist()) - set(meta.tasks))
        if unknown:
            raise LeRobotFormatError(f"{where}: task_index {unknown} not in the dataset's tasks "
                                     f"({'meta/tasks.parquet' if meta.version == 'v3.0' else 'meta/tasks.jsonl'})")
        out["task_index"] = task_index
        out["language_instruction"] = np.asarray([meta.tasks[int(i)].encode() for i in task_index], dtype=object)
    else:
        out["task_index"] = np.zeros(T, np.int64)
        task = episode.tasks[0] if episode.tasks else ""
        out["language_instruction"] = np.asarray([task.encode()] * T, dtype=object)
    out["episode_index"] = np.full(T, episode.index, np.int64)

    for cam in cameras:
        dtype = features[cam].get("dtype")
        if image_format == "none":
            out[cam] = np.asarray([b""] * T, dtype=object)
        elif dtype == "image":
            out[cam] = _image_column(table.column(cam), root, image_format, f"{where}, camera {cam!r}")
        else:
            seg = episode.videos[cam]
            encode = ENCODERS.get(image_format, _as_is)
            frames = video.decode_frames(
                root / seg.path, seg.from_timestamp + timestamps, encode, tolerance_s=source.tolerance_s,
                backend=source.video_backend, threads=source.decoder_threads, stats=decode_stats,
            )
            out[cam] = np.asarray(frames, dtype=object) if image_format in ENCODERS else np.stack(frames)
    return out


def _as_is(frame: np.ndarray) -> np.ndarray:
    return frame


def _image_column(column: Any, root: Path, image_format: str, where: str) -> np.ndarray:
    """An ``image`` feature's ``{bytes, path}`` structs -> encoded bytes (or decoded uint8 frames)."""
    out = []
    for value in column.to_pylist():
        data = value.get("bytes") if isinstance(value, Mapping) else value
        if data is None and isinstance(value, Mapping) and value.get("path"):
            p = Path(value["path"])
            p = p if p.is_absolute() else root / p
            if not p.is_file():
                raise LeRobotFormatError(f"{where}: frame file {p} is missing and the parquet holds no bytes")
            data = p.read_bytes()
        if not data:
            raise LeRobotFormatError(f"{where}: a frame has neither bytes nor a path")
        out.append(data)
    if image_format in ENCODERS:
        return np.asarray(out, dtype=object)
    from PIL import Image

    return np.stack([np.asarray(Image.open(io.BytesIO(b)).convert("RGB")) for b in out])


def raw_trajectory(source: LeRobotSource, arrays: Mapping[str, Any], episode: EpisodeInfo) -> Trajectory:
    """:func:`read_episode`'s arrays arranged as the raw trajectory of the module docstring (numpy)."""
    T = episode.length
    traj: Trajectory = {"observation": {}}
    for k, v in arrays.items():
        if k.startswith("observation.") or k in source.cameras:
            traj["observation"][k] = v
        else:
            traj[k] = v
    if source.action_keys != ["action"] or "action" not in arrays:
        parts = [np.asarray(arrays[k], np.float32).reshape(T, -1) for k in source.action_keys]
        traj["action"] = np.concatenate(parts, axis=1) if parts else np.zeros((T, 0), np.float32)
    traj["is_first"] = np.arange(T) == 0
    traj["is_last"] = np.arange(T) == T - 1
    traj["is_terminal"] = traj["is_last"].copy()
    traj["episode_metadata"] = {"episode_index": np.int64(episode.index),
                                "data_file": np.asarray(episode.data_file.encode(), dtype=object)}
    return traj


# --------------------------------------------------------------------------------------------------------------
# tf.data
# --------------------------------------------------------------------------------------------------------------


def _flat_spec(source: LeRobotSource) -> list[tuple[tuple[str, ...], Any, tuple[int, ...], bool]]:
    """(path in the raw trajectory, numpy dtype, per-step shape, along time?) of every leaf, in a fixed order."""
    features = source.meta.features
    spec: list[tuple[tuple[str, ...], Any, tuple[int, ...], bool]] = []
    for k, f in features.items():
        dtype = f.get("dtype")
        if k in INDEX_COLUMNS or (dtype in CAMERA_DTYPES and k not in source.cameras):
            continue
        place = ("observation", k) if (k.startswith("observation.") or k in source.cameras) else (k,)
        if dtype in CAMERA_DTYPES or dtype == "string":
            spec.append((place, object, (), True))
        else:
            spec.append((place, _NUMERIC.get(dtype, np.float32), tuple(int(s) for s in f.get("shape") or (1,)), True))
    if source.action_keys != ["action"] or "action" not in features:
        width = sum(int(np.prod(features[k].get("shape") or (1,))) for k in source.action_keys)
        spec = [s for s in spec if s[0] != ("action",)] + [(("action",), np.float32, (width,), True)]
    spec += [(("language_instruction",), object, (), True), (("timestamp",), np.float32, (), True)]
    spec += [((k,), np.int64, (), True) for k in ("frame_index", "index", "task_index", "episode_index")]
    spec += [((k,), np.bool_, (), True) for k in ("is_first", "is_last", "is_terminal")]
    spec += [(("episode_metadata", "episode_index"), np.int64, (), False),
             (("episode_metadata", "data_file"), object, (), False)]
    return spec


def _get(tree: Mapping[str, Any], path: tuple[str, ...]) -> Any:
    for p in path:
        tree = tree[p]
    return tree


def read_raw_trajectories(
    source: LeRobotSource,
    split: Sequence[int],
    *,
    shuffle: bool,
    seed: int,
    num_parallel_reads: int = 1,
    decode_images: bool = True,
) -> Any:
    """Episodes of ``split`` as a ``tf.data.Dataset`` of raw trajectories (see the module docstring)."""
    from prismatic.vla.datasets.pipeline.tf_setup import graph_fn, tf

    spec = _flat_spec(source)
    tf_dtype = {object: tf.string, np.float32: tf.float32, np.float64: tf.float64, np.int64: tf.int64,
                np.int32: tf.int32, np.int16: tf.int16, np.int8: tf.int8, np.uint8: tf.uint8, np.uint16: tf.uint16,
                np.uint32: tf.uint32, np.uint64: tf.uint64, np.bool_: tf.bool}
    order = episode_order(source, split, shuffle, seed)
    image_format = source.frame_encoding if decode_images else "none"

    def load(position: np.ndarray) -> list[np.ndarray]:
        episode = source.meta.episodes[int(position)]
        traj = raw_trajectory(source, read_episode(source, episode, image_format=image_format), episode)
        out = []
        for path, dtype, shape, along_time in spec:
            value = np.asarray(_get(traj, path))
            out.append(value.astype(dtype, copy=False) if dtype is not object else value.astype(object))
        return out

    def to_trajectory(position: Any) -> Trajectory:
        leaves = tf.numpy_function(load, [position], [tf_dtype[d] for _, d, _, _ in spec], stateful=False)
        traj: Trajectory = {}
        for (path, _, shape, along_time), leaf in zip(spec, leaves):
            leaf.set_shape([None, *shape] if along_time else [])
            node = traj
            for p in path[:-1]:
                node = node.setdefault(p, {})
            node[path[-1]] = leaf
        return traj

    ds = tf.data.Dataset.from_tensor_slices(np.asarray(order, np.int64))
    return ds.map(graph_fn(to_trajectory), num_parallel_calls=max(1, int(num_parallel_reads)), deterministic=True)


def num_episodes(source: LeRobotSource, split: Sequence[int]) -> int:
    return len(split)


def open_source(name: str, data_dir: str | os.PathLike, config: Mapping[str, Any]) -> LeRobotSource:
    """The ``lerobot`` format's opener (:func:`prismatic.vla.datasets.pipeline.formats.open_source`): ``name`` without
    a version (LeRobot datasets have none)."""
    return load_source(name.partition(":")[0], data_dir, config)
