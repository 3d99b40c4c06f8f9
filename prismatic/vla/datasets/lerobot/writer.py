"""Write episodes as a LeRobot dataset (v3.0 or v2.1) with pyarrow and PyAV, the layout lerobot itself writes.

In code: ``write_lerobot_dataset(episodes, root, fps=10, version="v3.0", video_codec="av1")``. An *episode* is a
mapping ``{feature: [T, ...] array, "task": str (or T strings)}``: uint8 ``[T, H, W, 3]`` arrays (or T PNG / JPEG
``bytes``) are cameras, everything else is a numeric feature (its per-step shape is the array's ``shape[1:]``).

* Cameras are ``video`` features encoded with ``video_codec``: ``"av1"`` (``libsvtav1``, lerobot's default),
  ``"h264"`` (``libx264``), both ``yuv420p`` and lossy (``crf``; lower is better), or ``"h264-rgb"`` (``libx264rgb``
  at ``crf`` 0: lossless, frames decode to exactly what was written, for tests and exact round trips); a keyframe
  every ``gop`` frames (lerobot's default 2). ``video_codec=None`` stores them as ``image`` features: PNG bytes in
  the data parquet (lossless).
* v3.0 packs ``episodes_per_file`` episodes into each data parquet and ``episodes_per_video_file`` into each MP4
  (encoded as one stream, so an episode may start between keyframes), with ``meta/episodes/chunk-000/
  file-000.parquet`` (one row per episode: rows, files, ``from_timestamp`` / ``to_timestamp``, ``stats/*``),
  ``meta/tasks.parquet``, ``meta/stats.json`` (min / max / mean / std / count / q01 ... q99) and ``meta/info.json``.
* v2.1 writes one parquet and one MP4 per episode, ``meta/episodes.jsonl``, ``meta/tasks.jsonl``,
  ``meta/episodes_stats.jsonl``, ``meta/stats.json`` and ``meta/info.json``.

Frame rows carry ``timestamp`` (``frame_index / fps``), ``frame_index``, ``episode_index``, ``index`` and
``task_index``. Vectors are written as fixed-size lists, scalars (shape ``[1]``) as plain values, as lerobot does.
"""

from __future__ import annotations

import io
import json
import os
import shutil
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional, Sequence

import numpy as np

CODECS = {
    "av1": ("libsvtav1", "yuv420p"),
    "h264": ("libx264", "yuv420p"),
    "h264-rgb": ("libx264rgb", "rgb24"),
}
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
V3_DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V3_VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
V2_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
V2_VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
CHUNKS_SIZE = 1000
INDEX_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


def _is_camera(value: Any) -> bool:
    if isinstance(value, (list, tuple)) and value and isinstance(value[0], (bytes, bytearray)):
        return True
    arr = np.asarray(value) if not isinstance(value, np.ndarray) else value
    return arr.dtype == np.uint8 and arr.ndim == 4 and arr.shape[-1] == 3


def _frames(value: Any) -> np.ndarray:
    """A camera's frames as uint8 ``[T, H, W, 3]`` (encoded bytes are decoded)."""
    if isinstance(value, (list, tuple)) and value and isinstance(value[0], (bytes, bytearray)):
        from PIL import Image

        return np.stack([np.asarray(Image.open(io.BytesIO(b)).convert("RGB")) for b in value])
    return np.asarray(value, dtype=np.uint8)


def _png_bytes(value: Any) -> list[bytes]:
    if isinstance(value, (list, tuple)) and value and isinstance(value[0], (bytes, bytearray)):
        return [bytes(b) for b in value]
    from PIL import Image

    out = []
    for frame in np.asarray(value, dtype=np.uint8):
        buffer = io.BytesIO()
        Image.fromarray(frame).save(buffer, format="PNG", compress_level=1)
        out.append(buffer.getvalue())
    return out


def _feature_stats(x: np.ndarray, quantiles: bool) -> dict[str, list[float]]:
    x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    out = {"min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(), "std": x.std(0).tolist(),
           "count": [int(len(x))]}
    if quantiles:
        for q in QUANTILES:
            out[f"q{int(round(q * 100)):02d}"] = np.quantile(x, q, axis=0).tolist()
    return out


def _image_stats(frames: np.ndarray, quantiles: bool) -> dict[str, Any]:
    """Per-channel statistics of frames in [0, 1], shaped ``[3, 1, 1]`` as lerobot stores them."""
    x = frames.reshape(-1, 3).astype(np.float64) / 255.0
    stats = _feature_stats(x, quantiles)
    return {k: (v if k == "count" else [[[c]] for c in v]) for k, v in stats.items()}


def _merge_stats(parts: list[dict[str, Any]], quantiles: bool, data: Optional[np.ndarray]) -> dict[str, Any]:
    """Dataset statistics of a numeric feature from all its frames (``data``), or merged from episodes."""
    if data is not None:
        return _feature_stats(data, quantiles)
    counts = np.asarray([p["count"][0] for p in parts], np.float64)
    shape = np.asarray(parts[0]["mean"]).shape
    means = np.stack([np.asarray(p["mean"]) for p in parts])
    stds = np.stack([np.asarray(p["std"]) for p in parts])
    w = counts.reshape(-1, *([1] * len(shape))) / counts.sum()
    mean = (w * means).sum(0)
    var = (w * (stds**2 + (means - mean) ** 2)).sum(0)
    out = {"min": np.min([p["min"] for p in parts], 0).tolist(), "max": np.max([p["max"] for p in parts], 0).tolist(),
           "mean": mean.tolist(), "std": np.sqrt(var).tolist(), "count": [int(counts.sum())]}
    if quantiles:  # count-weighted mean of the episodes' quantiles (lerobot approximates them too)
        for q in QUANTILES:
            k = f"q{int(round(q * 100)):02d}"
            out[k] = (w * np.stack([np.asarray(p[k]) for p in parts])).sum(0).tolist()
    return out


class _VideoFile:
    """One MP4 being written: frames of consecutive episodes in one stream, pts = frame number."""

    def __init__(self, path: Path, codec: str, fps: int, height: int, width: int, crf: Optional[int], gop: int,
                 preset: Optional[int]) -> None:
        import av

        os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its whole configuration at INFO level
        encoder, pix_fmt = CODECS[codec]
        options = {"g": str(int(gop))}
        if codec == "h264-rgb":
            options["crf"] = "0"
        elif crf is not None:
            options["crf"] = str(crf)
        if encoder == "libsvtav1":
            options["preset"] = str(8 if preset is None else preset)
        elif preset is not None:
            options["preset"] = str(preset)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.container = av.open(str(path), "w")
        self.stream = self.container.add_stream(encoder, rate=int(fps), options=options)
        self.stream.width, self.stream.height, self.stream.pix_fmt = width, height, pix_fmt
        self.frames = 0
        self.codec_name = "av1" if encoder == "libsvtav1" else "h264"
        self.pix_fmt = pix_fmt

    def add(self, frames: np.ndarray) -> tuple[int, int]:
        import av

        first = self.frames
        for frame in frames:
            vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")
            vf.pts = self.frames
            for packet in self.stream.encode(vf):
                self.container.mux(packet)
            self.frames += 1
        return first, self.frames

    def close(self) -> None:
        for packet in self.stream.encode():
            self.container.mux(packet)
        self.container.close()


def _arrow_column(values: np.ndarray, shape: Sequence[int], plain_lists: bool = False) -> Any:
    import pyarrow as pa

    values = np.asarray(values)
    if values.dtype.kind in "USO":
        return pa.array([v.decode() if isinstance(v, bytes) else str(v) for v in values.tolist()], pa.string())
    if list(shape) == [1]:
        return pa.array(values.reshape(len(values)))
    flat = pa.array(values.reshape(-1))
    arr = flat
    for size in reversed(list(shape)):
        if plain_lists:
            n = len(arr) // size
            arr = pa.ListArray.from_arrays(pa.array(np.arange(0, n * size + 1, size, dtype=np.int32)), arr)
        else:
            arr = pa.FixedSizeListArray.from_arrays(arr, size)
    return arr


def _image_struct(frames: list[bytes]) -> Any:
    import pyarrow as pa

    return pa.StructArray.from_arrays([pa.array(frames, pa.binary()), pa.array([None] * len(frames), pa.string())],
                                      names=["bytes", "path"])


def write_lerobot_dataset(
    episodes: Iterable[Mapping[str, Any]],
    root: str | os.PathLike,
    *,
    fps: int,
    version: str = "v3.0",
    video_codec: Optional[str] = "av1",
    crf: Optional[int] = None,
    gop: int = 2,
    preset: Optional[int] = None,
    episodes_per_file: int = 1000,
    episodes_per_video_file: Optional[int] = None,
    names: Optional[Mapping[str, Sequence[str]]] = None,
    cameras: Optional[Sequence[str]] = None,
    robot_type: Optional[str] = None,
    overwrite: bool = False,
) -> Path:
    """Write ``episodes`` as a LeRobot dataset in ``root`` (see the module docstring); returns ``root``.

    ``cameras`` names the camera features when inferring them (uint8 ``[T, H, W, 3]`` or lists of ``bytes``) would
    be ambiguous, e.g. beside a string feature given as bytes; ``names`` gives features' ``names`` in info.json.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    if version not in ("v3.0", "v2.1"):
        raise ValueError(f"version must be 'v3.0' or 'v2.1', got {version!r}")
    if video_codec is not None and video_codec not in CODECS:
        raise ValueError(f"video_codec must be one of {sorted(CODECS)} or None (PNG images), got {video_codec!r}")
    root = Path(root)
    if root.exists() and any(root.iterdir()):
        if not overwrite:
            raise FileExistsError(f"{root} exists and is not empty; pass overwrite=True (--overwrite) to replace it")
        shutil.rmtree(root)
    (root / "meta").mkdir(parents=True, exist_ok=True)
    v3 = version == "v3.0"
    per_video = int(episodes_per_video_file or episodes_per_file)
    default_crf = {"av1": 30, "h264": 23, "h264-rgb": 0}
    crf = crf if crf is not None else default_crf.get(video_codec or "", None)

    features: dict[str, dict[str, Any]] = {}
    camera_names = None if cameras is None else set(cameras)
    cameras = []
    tasks: dict[str, int] = {}
    episode_rows: list[dict[str, Any]] = []
    all_numeric: dict[str, list[np.ndarray]] = {}
    image_stats: dict[str, list[dict[str, Any]]] = {}
    total_frames = 0
    data_buffer: list[dict[str, Any]] = []  # v3.0: tables of the current data file
    data_file_index = 0
    videos: dict[str, _VideoFile] = {}
    video_file_index = 0
    episodes_in_video = 0

    def chunk_file(i: int) -> tuple[int, int]:
        return i // CHUNKS_SIZE, i % CHUNKS_SIZE

    def flush_data() -> None:
        nonlocal data_buffer, data_file_index
        if not data_buffer:
            return
        c, f = chunk_file(data_file_index)
        path = root / V3_DATA_PATH.format(chunk_index=c, file_index=f)
        path.parent.mkdir(parents=True, exist_ok=True)
        with pq.ParquetWriter(path, data_buffer[0].schema) as writer:
            for table in data_buffer:  # one row group per episode, as lerobot writes them
                writer.write_table(table)
        data_buffer = []
        data_file_index += 1

    def close_videos() -> None:
        nonlocal videos, video_file_index, episodes_in_video
        for v in videos.values():
            v.close()
        if videos:
            video_file_index += 1
        videos, episodes_in_video = {}, 0

    for e, episode in enumerate(episodes):
        episode = dict(episode)
        task = episode.pop("task", None)
        frame_tasks = episode.pop("tasks", None)
        if not episode:
            raise ValueError(f"episode {e} has no features")
        lengths = {k: len(v) for k, v in episode.items()}
        T = next(iter(lengths.values()))
        if len(set(lengths.values())) != 1 or T == 0:
            raise ValueError(f"episode {e}: every feature needs the same, non-zero length T; got {lengths}")
        if frame_tasks is None:
            if not isinstance(task, str) or not task:
                raise ValueError(f"episode {e} needs a 'task' (the language instruction)")
            frame_tasks = [task] * T
        frame_tasks = [t.decode() if isinstance(t, bytes) else str(t) for t in frame_tasks]
        for t in frame_tasks:
            tasks.setdefault(t, len(tasks))
        if e == 0:
            for k, v in episode.items():
                if (k in camera_names) if camera_names is not None else _is_camera(v):
                    cameras.append(k)
                    h, w = _frames(v[:1]).shape[1:3]
                    spec: dict[str, Any] = {"dtype": "video" if video_codec else "image", "shape": [int(h), int(w), 3],
                                            "names": ["height", "width", "channels"]}
                    if video_codec:
                        encoder, pix_fmt = CODECS[video_codec]
                        spec["info"] = {"video.height": int(h), "video.width": int(w),
                                        "video.codec": "av1" if encoder == "libsvtav1" else "h264",
                                        "video.pix_fmt": pix_fmt, "video.is_depth_map": False, "video.fps": int(fps),
                                        "video.channels": 3, "has_audio": False}
                    features[k] = spec
                else:
                    arr = np.asarray(v)
                    dtype = "string" if arr.dtype.kind in "USO" else str(arr.dtype)
                    shape = list(arr.shape[1:]) or [1]
                    features[k] = {"dtype": dtype, "shape": shape,
                                   "names": list(names[k]) if names and k in names else None}
        missing = sorted(set(features) - set(episode))
        if missing or set(episode) - set(features):
            raise ValueError(f"episode {e} has features {sorted(episode)}, the first had {sorted(features)}")

        row: dict[str, Any] = {"episode_index": e, "tasks": list(dict.fromkeys(frame_tasks)), "length": T}
        columns: dict[str, Any] = {}
        ep_stats: dict[str, Any] = {}
        for k in features:
            if k in cameras:
                continue
            arr = np.asarray(episode[k])
            if features[k]["dtype"] != "string":
                arr = arr.astype(features[k]["dtype"])
                all_numeric.setdefault(k, []).append(arr)
                ep_stats[k] = _feature_stats(arr, v3)
            columns[k] = _arrow_column(arr, features[k]["shape"])
        for k in cameras:
            if video_codec is None:
                pngs = _png_bytes(episode[k])
                columns[k] = _image_struct(pngs)
                frames = _frames(pngs)
            else:
                frames = _frames(episode[k])
            stats = _image_stats(frames, v3)
            ep_stats[k] = stats
            image_stats.setdefault(k, []).append(stats)
        frame_index = np.arange(T, dtype=np.int64)
        columns["timestamp"] = pa.array((frame_index / float(fps)).astype(np.float32))
        columns["frame_index"] = pa.array(frame_index)
        columns["episode_index"] = pa.array(np.full(T, e, np.int64))
        columns["index"] = pa.array(total_frames + frame_index)
        columns["task_index"] = pa.array(np.asarray([tasks[t] for t in frame_tasks], np.int64))
        for k in INDEX_FEATURES:
            ep_stats[k] = _feature_stats(columns[k].to_numpy(zero_copy_only=False), v3)
        table = pa.table(columns)

        if v3:
            if len(data_buffer) == int(episodes_per_file):
                flush_data()
            c, f = chunk_file(data_file_index)
            data_buffer.append(table)
            row.update({"data/chunk_index": c, "data/file_index": f, "dataset_from_index": total_frames,
                        "dataset_to_index": total_frames + T})
            if video_codec:
                if episodes_in_video == per_video:
                    close_videos()
                for k in cameras:
                    if k not in videos:
                        vc, vf = chunk_file(video_file_index)
                        h, w = features[k]["shape"][:2]
                        videos[k] = _VideoFile(root / V3_VIDEO_PATH.format(video_key=k, chunk_index=vc, file_index=vf),
                                               video_codec, fps, h, w, crf, gop, preset)
                    first, last = videos[k].add(_frames(episode[k]))
                    vc, vf = chunk_file(video_file_index)
                    row.update({f"videos/{k}/chunk_index": vc, f"videos/{k}/file_index": vf,
                                f"videos/{k}/from_timestamp": first / float(fps),
                                f"videos/{k}/to_timestamp": last / float(fps)})
                episodes_in_video += 1
        else:
            chunk = e // CHUNKS_SIZE
            path = root / V2_DATA_PATH.format(episode_chunk=chunk, episode_index=e)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table, path)
            for k in cameras if video_codec else []:
                h, w = features[k]["shape"][:2]
                vfile = _VideoFile(root / V2_VIDEO_PATH.format(episode_chunk=chunk, video_key=k, episode_index=e),
                                   video_codec, fps, h, w, crf, gop, preset)
                vfile.add(_frames(episode[k]))
                vfile.close()
        row["stats"] = ep_stats
        episode_rows.append(row)
        total_frames += T

    if not episode_rows:
        raise ValueError("no episodes to write")
    if v3:
        flush_data()
        close_videos()

    all_features = {**features, **INDEX_FEATURES}
    dataset_stats = {}
    for k in features:
        if k in cameras:
            dataset_stats[k] = _merge_stats(image_stats[k], v3, None)
        elif features[k]["dtype"] != "string":
            dataset_stats[k] = _merge_stats([], v3, np.concatenate(all_numeric[k]))
    for k in INDEX_FEATURES:
        dataset_stats[k] = _merge_stats([r["stats"][k] for r in episode_rows], v3, None)
    n = len(episode_rows)
    info: dict[str, Any] = {
        "codebase_version": version,
        "robot_type": robot_type,
        "total_episodes": n,
        "total_frames": total_frames,
        "total_tasks": len(tasks),
    }
    if v3:
        info.update({"chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,
                     "fps": int(fps), "splits": {"train": f"0:{n}"}, "data_path": V3_DATA_PATH,
                     "video_path": V3_VIDEO_PATH if video_codec else None, "features": all_features})
    else:
        info.update({"total_videos": n * len(cameras) if video_codec else 0,
                     "total_chunks": (n - 1) // CHUNKS_SIZE + 1, "chunks_size": CHUNKS_SIZE, "fps": int(fps),
                     "splits": {"train": f"0:{n}"}, "data_path": V2_DATA_PATH,
                     "video_path": V2_VIDEO_PATH if video_codec else None, "features": all_features})
    (root / "meta/info.json").write_text(json.dumps(info, indent=4))
    (root / "meta/stats.json").write_text(json.dumps(dataset_stats, indent=4))

    if v3:
        pq.write_table(pa.table({"task_index": pa.array(list(tasks.values()), pa.int64()),
                                 "task": pa.array(list(tasks), pa.string())}), root / "meta/tasks.parquet")
        flat_rows = []
        for r in episode_rows:
            flat = {k: v for k, v in r.items() if k != "stats"}
            for feat, st in r["stats"].items():
                for s, v in st.items():
                    flat[f"stats/{feat}/{s}"] = v
            flat["meta/episodes/chunk_index"] = 0
            flat["meta/episodes/file_index"] = 0
            flat_rows.append(flat)
        path = root / "meta/episodes/chunk-000/file-000.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(flat_rows), path)
    else:
        with open(root / "meta/tasks.jsonl", "w") as f:
            for t, i in tasks.items():
                f.write(json.dumps({"task_index": i, "task": t}) + "\n")
        with open(root / "meta/episodes.jsonl", "w") as f:
            for r in episode_rows:
                f.write(json.dumps({"episode_index": r["episode_index"], "tasks": r["tasks"],
                                    "length": r["length"]}) + "\n")
        with open(root / "meta/episodes_stats.jsonl", "w") as f:
            for r in episode_rows:
                f.write(json.dumps({"episode_index": r["episode_index"], "stats": r["stats"]}) + "\n")
    return root
