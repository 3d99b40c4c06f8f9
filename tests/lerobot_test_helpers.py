"""Tiny LeRobot datasets written by hand for the reader's tests: parquet with pyarrow, MP4 with PyAV.

Independent of :mod:`prismatic.vla.datasets.lerobot.writer` on purpose (the reader is checked against the format,
not only against our own writer), and written the way lerobot's variants look on the hub:

* ``write_v30``: several episodes per data file and per video file (their boundaries differ, so an episode starts
  in the middle of a data file, of a video file and of a GOP), the task text as pandas' unnamed index
  (``__index_level_0__``) in ``meta/tasks.parquet``; ``converted=True`` gives the flavour of datasets converted from
  v2.1 (vectors as plain lists, an ``fps`` in every feature, another column order, no quantiles);
* ``write_v21``: one parquet and one MP4 per episode, ``meta/episodes.jsonl`` / ``tasks.jsonl``.

Frames are a coloured square moving over a grey table (edges on even pixels, so yuv420p's chroma subsampling
loses little); states and actions are seeded random floats; episodes alternate between two tasks.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Optional

import numpy as np

CAMERA = "observation.images.top"
WRIST = "observation.images.wrist"
TASKS = ("pick up the red block", "open the drawer")
ENCODERS = {"h264-rgb": ("libx264rgb", "rgb24", {"crf": "0"}), "h264": ("libx264", "yuv420p", {"crf": "12"}),
            "av1": ("libsvtav1", "yuv420p", {"crf": "10", "preset": "8"})}


def frames_for(episode: int, length: int, size: int = 64, offset: int = 0) -> np.ndarray:
    out = np.full((length, size, size, 3), 128, np.uint8)
    out[:, : size // 8] = 90
    for t in range(length):
        x = 2 * ((3 * t + 5 * episode + offset) % (size // 2 - 8))
        y = 2 * ((episode * 3) % (size // 4)) + 8
        out[t, y : y + 12, x : x + 14] = (220 - 30 * (episode % 3), 40 + 20 * (episode % 4), 60)
    return out


def make_episodes(lengths: list[int], size: int = 64, seed: int = 0, wrist: bool = False) -> list[dict[str, Any]]:
    rng = np.random.default_rng(seed)
    episodes = []
    for e, T in enumerate(lengths):
        ep = {CAMERA: frames_for(e, T, size), "observation.state": rng.normal(size=(T, 6)).astype(np.float32),
              "action": rng.uniform(-1, 1, size=(T, 7)).astype(np.float32), "task": TASKS[e % 2]}
        if wrist:
            ep[WRIST] = frames_for(e, T, size, offset=7)[:, ::-1].copy()
        episodes.append(ep)
    return episodes


def encode_mp4(path: Path, frames: np.ndarray, fps: int, codec: str, gop: int) -> None:
    import av

    encoder, pix_fmt, options = ENCODERS[codec]
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream(encoder, rate=fps, options={**options, "g": str(gop)})
        stream.height, stream.width, stream.pix_fmt = frames.shape[1], frames.shape[2], pix_fmt
        for i, frame in enumerate(frames):
            vf = av.VideoFrame.from_ndarray(frame, format="rgb24")
            vf.pts = i
            for packet in stream.encode(vf):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def _vectors(x: np.ndarray, plain: bool) -> Any:
    import pyarrow as pa

    flat = pa.array(x.reshape(-1))
    if plain:
        return pa.ListArray.from_arrays(pa.array(np.arange(0, x.size + 1, x.shape[1], dtype=np.int32)), flat)
    return pa.FixedSizeListArray.from_arrays(flat, x.shape[1])


def _features(episodes: list[dict[str, Any]], fps: int, cameras: list[str], dtype: str, converted: bool) -> dict:
    size = episodes[0][CAMERA].shape[1]
    feats: dict[str, Any] = {}
    for cam in cameras:
        feats[cam] = {"dtype": dtype, "shape": [size, size, 3], "names": ["height", "width", "channels"]}
        if dtype == "video":
            feats[cam]["info"] = {"video.fps": fps, "video.codec": "h264", "video.pix_fmt": "yuv420p"}
    feats["observation.state"] = {"dtype": "float32", "shape": [6], "names": None}
    feats["action"] = {"dtype": "float32", "shape": [7], "names": None}
    for k in ("timestamp",):
        feats[k] = {"dtype": "float32", "shape": [1], "names": None}
    for k in ("frame_index", "episode_index", "index", "task_index"):
        feats[k] = {"dtype": "int64", "shape": [1], "names": None}
    if converted:
        for f in feats.values():
            if f["dtype"] != "video":
                f["fps"] = fps
    return feats


def _frame_table(episode: dict[str, Any], e: int, start: int, fps: int, plain: bool,
                 image_cameras: list[str]) -> Any:
    import io

    import pyarrow as pa
    from PIL import Image

    T = len(episode["action"])
    cols: dict[str, Any] = {}
    for cam in image_cameras:
        pngs = []
        for frame in episode[cam]:
            buf = io.BytesIO()
            Image.fromarray(frame).save(buf, format="PNG")
            pngs.append(buf.getvalue())
        cols[cam] = pa.StructArray.from_arrays([pa.array(pngs, pa.binary()), pa.array([None] * T, pa.string())],
                                               names=["bytes", "path"])
    cols["observation.state"] = _vectors(episode["observation.state"], plain)
    cols["action"] = _vectors(episode["action"], plain)
    cols["timestamp"] = pa.array((np.arange(T) / fps).astype(np.float32))
    cols["frame_index"] = pa.array(np.arange(T, dtype=np.int64))
    cols["episode_index"] = pa.array(np.full(T, e, np.int64))
    cols["index"] = pa.array(start + np.arange(T, dtype=np.int64))
    cols["task_index"] = pa.array(np.full(T, TASKS.index(episode["task"]), np.int64))
    return pa.table(cols)


def write_v30(root: Path, episodes: list[dict[str, Any]], *, fps: int = 10, codec: Optional[str] = "h264-rgb",
              gop: int = 4, per_data_file: int = 3, per_video_file: int = 2, converted: bool = False,
              version: str = "v3.0") -> Path:
    """A v3.0 dataset (see the module docstring); ``codec=None`` stores the camera(s) as PNG ``image`` features."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    cameras = [c for c in (CAMERA, WRIST) if c in episodes[0]]
    (root / "meta").mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    start = 0
    # data files
    for f0 in range(0, len(episodes), per_data_file):
        tables = []
        for e in range(f0, min(f0 + per_data_file, len(episodes))):
            T = len(episodes[e]["action"])
            tables.append(_frame_table(episodes[e], e, start, fps, converted, cameras if codec is None else []))
            rows.append({"episode_index": e, "tasks": [episodes[e]["task"]], "length": T,
                         "data/chunk_index": 0, "data/file_index": f0 // per_data_file,
                         "dataset_from_index": start, "dataset_to_index": start + T})
            start += T
        path = root / f"data/chunk-000/file-{f0 // per_data_file:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.concat_tables(tables), path, row_group_size=5)  # row groups cut across episodes
    # video files: running time of the earlier episodes of the same file
    if codec is not None:
        for cam in cameras:
            for f0 in range(0, len(episodes), per_video_file):
                group = list(range(f0, min(f0 + per_video_file, len(episodes))))
                t0 = 0
                for e in group:
                    T = len(episodes[e]["action"])
                    rows[e].update({f"videos/{cam}/chunk_index": 0, f"videos/{cam}/file_index": f0 // per_video_file,
                                    f"videos/{cam}/from_timestamp": t0 / fps, f"videos/{cam}/to_timestamp": (t0 + T) / fps})
                    t0 += T
                encode_mp4(root / f"videos/{cam}/chunk-000/file-{f0 // per_video_file:03d}.mp4",
                           np.concatenate([episodes[e][cam] for e in group]), fps, codec, gop)
    for r in rows:
        e = r["episode_index"]
        r["stats/action/mean"] = episodes[e]["action"].mean(0).tolist()
        r["meta/episodes/chunk_index"], r["meta/episodes/file_index"] = 0, 0
    if converted:  # another column order
        rows = [dict(reversed(list(r.items()))) for r in rows]
    path = root / "meta/episodes/chunk-000/file-000.parquet"
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows), path)
    tasks = pa.table({"task_index": pa.array(range(len(TASKS)), pa.int64()), "__index_level_0__": list(TASKS)})
    pq.write_table(tasks, root / "meta/tasks.parquet")
    total = sum(len(e["action"]) for e in episodes)
    info = {"codebase_version": version, "robot_type": "test", "total_episodes": len(episodes), "total_frames": total,
            "total_tasks": len(TASKS), "chunks_size": 1000, "fps": fps, "splits": {"train": f"0:{len(episodes)}"},
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4" if codec else None,
            "features": _features(episodes, fps, cameras, "video" if codec else "image", converted)}
    (root / "meta/info.json").write_text(json.dumps(info, indent=2))
    stats = {"action": {"min": [-1.0] * 7, "max": [1.0] * 7, "mean": [0.0] * 7, "std": [0.5] * 7, "count": [total]}}
    (root / "meta/stats.json").write_text(json.dumps(stats))
    return root


def write_v21(root: Path, episodes: list[dict[str, Any]], *, fps: int = 10, codec: Optional[str] = "h264-rgb",
              gop: int = 4) -> Path:
    """A v2.1 dataset: one parquet and one MP4 per episode."""
    import pyarrow.parquet as pq

    cameras = [c for c in (CAMERA, WRIST) if c in episodes[0]]
    (root / "meta").mkdir(parents=True, exist_ok=True)
    start = 0
    lines = []
    for e, ep in enumerate(episodes):
        T = len(ep["action"])
        path = root / f"data/chunk-000/episode_{e:06d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(_frame_table(ep, e, start, fps, False, cameras if codec is None else []), path)
        if codec is not None:
            for cam in cameras:
                encode_mp4(root / f"videos/chunk-000/{cam}/episode_{e:06d}.mp4", ep[cam], fps, codec, gop)
        lines.append(json.dumps({"episode_index": e, "tasks": [ep["task"]], "length": T}))
        start += T
    (root / "meta/episodes.jsonl").write_text("\n".join(lines) + "\n")
    (root / "meta/tasks.jsonl").write_text("".join(json.dumps({"task_index": i, "task": t}) + "\n"
                                                   for i, t in enumerate(TASKS)))
    (root / "meta/episodes_stats.jsonl").write_text("")
    info = {"codebase_version": "v2.1", "robot_type": "test", "total_episodes": len(episodes), "total_frames": start,
            "total_tasks": len(TASKS), "total_videos": len(episodes) * len(cameras), "total_chunks": 1,
            "chunks_size": 1000, "fps": fps, "splits": {"train": f"0:{len(episodes)}"},
            "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4" if codec else None,
            "features": _features(episodes, fps, cameras, "video" if codec else "image", False)}
    (root / "meta/info.json").write_text(json.dumps(info, indent=2))
    return root


def as_rlds_episodes(episodes: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The same episodes in the RLDS layout (``observation/image``, ``observation/state``, ``action``, instruction)."""
    return [{"steps": {"observation": {"image": ep[CAMERA], "state": ep["observation.state"]},
                       "action": ep["action"], "language_instruction": [ep["task"]] * len(ep["action"])}}
            for ep in episodes]


def identity(traj: dict[str, Any]) -> dict[str, Any]:
    return traj


def register_twins(rlds_name: str, lerobot_name: str, lerobot_root: Path, camera: str = CAMERA, **extra: Any) -> None:
    """Register an RLDS dataset and a LeRobot dataset holding the same episodes, read the same way."""
    from prismatic.vla.datasets.lerobot.config import register_lerobot_dataset
    from prismatic.vla.datasets.oxe.registry import register_dataset

    register_dataset(rlds_name, {"image_obs_keys": {"primary": "image"}, "state_obs_keys": ["state"],
                                 "state_encoding": -1, "action_encoding": 1, **extra}, identity, overwrite=True)
    register_lerobot_dataset(lerobot_name, root=str(lerobot_root), cameras={"primary": camera},
                             state=["observation.state"], state_encoding=-1, action_encoding=1, transform=identity,
                             overwrite=True, **extra)
