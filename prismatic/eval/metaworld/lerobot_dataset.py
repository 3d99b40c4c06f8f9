"""The Meta-World demonstrations as a LeRobot dataset: the same episodes as ``metaworld_mt``, in LeRobot's format.

Importing this module registers dataset ``metaworld_mt_lerobot`` (train with ``--dataset_modules
prismatic.eval.metaworld.lerobot_dataset --vla.data_mix metaworld_mt_lerobot``), read from
``<data root>/metaworld_mt_lerobot`` with the same standardization transform, action encoding and mask as the RLDS
``metaworld_mt``. Its features are what :func:`prismatic.vla.datasets.convert_formats.rlds_to_lerobot` makes of
``metaworld_mt``, so a converted copy and a directly collected one read the same::

    observation.images.image        video (AV1 by default) or PNG image, [size, size, 3]; camera ``primary``
    observation.images.wrist_image  the same from the wrist camera (``gripperPOV``); camera ``wrist``
    observation.state          float32 [4]  hand xyz, gripper opening
    action                     float32 [4]  xyz delta, gripper effort (+1 = close)
    next.reward, next.discount float32;  next.done bool;  the task text = the language instruction

Written by ``scripts/collect_metaworld.py --format lerobot`` (:func:`collect_lerobot`) or converted from the RLDS
copy with ``scripts/convert_lerobot.py to-lerobot --name metaworld_mt``. The tfds writer stores episodes in an
order of its own, so only the converted copy has the RLDS copy's episode order (and, written with
``--video-codec none``, its exact frames: the two then train to the same losses).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Optional

import numpy as np

from prismatic.eval.metaworld.dataset import DATASET_CONFIG, metaworld_transform
from prismatic.vla.datasets.lerobot.config import register_lerobot_dataset

DATASET_NAME = "metaworld_mt_lerobot"
CAMERA = "observation.images.image"
WRIST_CAMERA = "observation.images.wrist_image"
FPS = 80  # the environments' render_fps (one frame per env step); only the timestamps depend on it


def to_lerobot_episode(episode: dict[str, Any]) -> dict[str, Any]:
    """An episode as :func:`~prismatic.eval.metaworld.experts.expert_episodes` yields it -> LeRobot features."""
    steps = episode["steps"]
    T = len(steps["action"])
    frames = {CAMERA: steps["observation"]["image"]}  # uint8 frames or PNG bytes
    if "wrist_image" in steps["observation"]:
        frames[WRIST_CAMERA] = steps["observation"]["wrist_image"]
    return {
        **frames,
        "observation.state": np.asarray(steps["observation"]["state"], np.float32),
        "action": np.asarray(steps["action"], np.float32),
        "next.reward": np.asarray(steps.get("reward", np.zeros(T)), np.float32),
        "next.discount": np.asarray(steps.get("discount", np.ones(T)), np.float32),
        "next.done": np.arange(T) == T - 1,
        "tasks": [str(x.decode() if isinstance(x, bytes) else x) for x in steps["language_instruction"]],
    }


def write_lerobot(episodes: Iterable[dict[str, Any]], data_dir: str | os.PathLike, *, video_codec: Optional[str] = "av1",
                  version: str = "v3.0", overwrite: bool = False, **writer_kwargs: Any) -> Path:
    """Write expert episodes as ``data_dir/metaworld_mt_lerobot``; returns that folder. ``writer_kwargs`` (``crf``,
    ``gop``, ``episodes_per_file``, ...) go to :func:`~prismatic.vla.datasets.lerobot.writer.write_lerobot_dataset`;
    at its defaults (AV1, crf 30, yuv420p, a keyframe every 2 frames, as lerobot) 64-px frames come back within
    about 4.3 grey levels on average (mean absolute error), 2.7 of which is yuv420p's chroma subsampling; write
    with ``video_codec=None`` (PNG) for exact frames."""
    from prismatic.vla.datasets.lerobot.writer import write_lerobot_dataset

    return write_lerobot_dataset((to_lerobot_episode(e) for e in episodes), Path(data_dir) / DATASET_NAME, fps=FPS,
                                 version=version, video_codec=video_codec, cameras=[CAMERA, WRIST_CAMERA],
                                 robot_type="sawyer",
                                 overwrite=overwrite, **writer_kwargs)


def collect_lerobot(out: str | Path, tasks: list[str], episodes_per_task: int | Mapping[str, int], *,
                    size: int = 128, seed: int = 0, camera: Optional[str] = None, overwrite: bool = False,
                    workers: Optional[int] = None, video_codec: Optional[str] = "av1", version: str = "v3.0",
                    action_noise: float = 0.0) -> dict[str, dict[str, float]]:
    """:func:`prismatic.eval.metaworld.collect.collect`, written as a LeRobot dataset; same per-task summary."""
    from prismatic.eval.metaworld.collect import _parallel_episodes, episode_counts
    from prismatic.eval.metaworld.env import DEFAULT_CAMERA, TASK_INSTRUCTIONS

    unknown = [t for t in tasks if t not in TASK_INSTRUCTIONS]
    if unknown:
        raise ValueError(f"unknown task(s) {unknown}; tasks with instructions: {sorted(TASK_INSTRUCTIONS)}")
    workers = max(1, min(workers or os.cpu_count() or 1, sum(episode_counts(tasks, episodes_per_task).values())))
    stats = {task: {"episodes": 0, "steps": 0, "seconds": 0.0} for task in tasks}
    start = time.perf_counter()

    def episodes() -> Iterator[dict[str, Any]]:
        for task, episode in _parallel_episodes(tasks, episodes_per_task, seed, size, camera or DEFAULT_CAMERA,
                                                workers, action_noise):
            stats[task]["episodes"] += 1
            stats[task]["steps"] += len(episode["steps"]["action"])
            stats[task]["seconds"] = time.perf_counter() - start
            yield episode

    path = write_lerobot(episodes(), out, video_codec=video_codec, version=version, overwrite=overwrite)
    for task, s in stats.items():
        print(f"{task}: {s['episodes']} episodes, {s['steps']} steps, done after {s['seconds']:.1f} s")
    print(f"wrote {path}")
    return stats


register_lerobot_dataset(
    DATASET_NAME,
    root=DATASET_NAME,
    cameras={"primary": CAMERA, "wrist": WRIST_CAMERA},
    state=["observation.state"],
    state_encoding=DATASET_CONFIG["state_encoding"],
    action_encoding=DATASET_CONFIG["action_encoding"],
    action_normalization_mask=DATASET_CONFIG["action_normalization_mask"],
    transform=metaworld_transform,
    overwrite=True,
)
