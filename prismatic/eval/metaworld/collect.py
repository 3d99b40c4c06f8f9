"""Collect Meta-World scripted-expert demonstrations as the RLDS dataset ``metaworld_mt``.

Command line: ``python scripts/collect_metaworld.py --out DATA_DIR [--tasks ...] [--episodes-per-task 100] ...``;
in code: ``collect(DATA_DIR, tasks, episodes_per_task, size=, seed=, camera=, overwrite=, workers=,
action_noise=)``, where ``episodes_per_task`` is one count for every task or a ``{task: count}`` mapping
(``--task-episodes TASK=N``), e.g. to give a task with short demonstrations as many transitions as the others, and
``action_noise`` (``--action-noise``) perturbs the executed actions while the expert's own are recorded
(:func:`prismatic.eval.metaworld.experts.expert_episodes`).

Runs each task's scripted expert on distinct *training* goals (MT1 seed ``2 * seed``; evaluation uses the
held-out goals of ``2 * seed + 1``), ending episodes on success, keeps the successful ones, and writes
``DATA_DIR/metaworld_mt/<DATASET_VERSION>`` (layout: :mod:`prismatic.eval.metaworld.dataset`: the primary and the wrist frames,
the state, the action). To train on it, use DATA_DIR
as the data root and name ``prismatic.eval.metaworld.dataset`` in the trainer's ``--data.dataset_modules``.

Rollouts are CPU-bound (physics and software rendering, one core each), so tasks run in ``workers`` processes
at once (default: one per core); the episodes reach the writer in task order, so the dataset does not depend on
the number of workers.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue as queue_lib
import time
from pathlib import Path
from typing import Any, Iterator, Mapping

from prismatic.eval.metaworld.env import DEFAULT_CAMERA, TASK_INSTRUCTIONS
from prismatic.eval.metaworld.experts import check_action_noise, expert_episodes
from prismatic.util.progress import progress_bar

DEFAULT_TASKS = "window-open-v3,button-press-topdown-v3,drawer-open-v3"


def episode_counts(tasks: list[str], episodes_per_task: int | Mapping[str, int]) -> dict[str, int]:
    """Demonstrations to collect per task, from one count for all tasks or a ``{task: count}`` mapping."""
    if isinstance(episodes_per_task, int):
        counts = {task: episodes_per_task for task in tasks}
    else:
        missing = [t for t in tasks if t not in episodes_per_task]
        extra = [t for t in episodes_per_task if t not in tasks]
        if missing or extra:
            raise ValueError(f"episode counts must name exactly the tasks {tasks}: missing {missing}, not a task "
                             f"here {extra}")
        counts = {task: int(episodes_per_task[task]) for task in tasks}
    bad = {t: n for t, n in counts.items() if n < 1}
    if bad:
        raise ValueError(f"every task needs at least one demonstration, got {bad}")
    return counts


def parse_task_episodes(items: list[str], tasks: list[str], default: int | Mapping[str, int]) -> dict[str, int]:
    """``["button-press-topdown-v3=135", ...]`` (``--task-episodes``) over ``default`` (one count for all tasks, or a
    count per task) for the tasks they do not name."""
    counts = episode_counts(tasks, default)
    for item in items:
        task, sep, count = item.partition("=")
        if not sep or not count.strip().isdigit():
            raise ValueError(f"--task-episodes takes TASK=N (e.g. button-press-topdown-v3=135), got {item!r}")
        if task not in counts:
            raise ValueError(f"--task-episodes names {task!r}, which is not one of the tasks {tasks}")
        counts[task] = int(count)
    return episode_counts(tasks, counts)


def _rollout_task(task: str, episodes_per_task: int, seed: int, size: int, camera: str, action_noise: float,
                  queue: Any) -> None:
    """Worker process: put each successful expert episode of ``task`` on ``queue``, then ``None``."""
    from prismatic.vla.datasets.rlds.writer import encode_png_frames  # the writers import TensorFlow: only here

    try:
        for episode in expert_episodes(task, episodes_per_task, seed=seed, size=size, camera=camera,
                                       action_noise=action_noise):
            obs = episode["steps"]["observation"]
            for key in ("image", "wrist_image"):  # here, in parallel, not in the one writer process
                obs[key] = encode_png_frames(obs[key])
            queue.put(episode)
        queue.put(None)
    except BaseException as exc:  # hand the failure to the parent, which re-raises it
        queue.put(RuntimeError(f"collecting {task} failed: {exc!r}"))


def _parallel_episodes(tasks: list[str], episodes_per_task: int | Mapping[str, int], seed: int, size: int,
                       camera: str, workers: int, action_noise: float = 0.0
                       ) -> Iterator[tuple[str, dict[str, Any]]]:
    """Yield ``(task, episode)`` in task order while up to ``workers`` processes roll tasks out concurrently."""
    counts = episode_counts(tasks, episodes_per_task)
    ctx = mp.get_context("spawn")  # no fork of a process that may hold TensorFlow / GL state
    queues = [ctx.Queue() for _ in tasks]  # unbounded: a worker ahead of the writer must not block
    procs = [ctx.Process(target=_rollout_task, args=(t, counts[t], seed, size, camera, action_noise, q), daemon=True)
             for t, q in zip(tasks, queues)]
    try:
        for proc in procs[:workers]:
            proc.start()
        for i, (task, queue) in enumerate(zip(tasks, queues)):
            while True:
                try:
                    item = queue.get(timeout=10)
                except queue_lib.Empty:
                    if not procs[i].is_alive():  # died without a word (e.g. a crash in the renderer)
                        raise RuntimeError(f"the worker collecting {task} exited with code {procs[i].exitcode}")
                    continue
                if item is None:
                    break
                if isinstance(item, BaseException):
                    raise item
                yield task, item
            procs[i].join()
            if i + workers < len(procs):
                procs[i + workers].start()
    finally:
        for proc in procs:
            if proc.is_alive():
                proc.kill()


def collect(
    out: str | Path,
    tasks: list[str],
    episodes_per_task: int | Mapping[str, int],
    *,
    size: int = 128,
    seed: int = 0,
    camera: str = DEFAULT_CAMERA,
    overwrite: bool = False,
    workers: int | None = None,
    action_noise: float = 0.0,
) -> dict[str, dict[str, float]]:
    """Collect and write the dataset; returns per-task ``{"episodes", "steps", "seconds"}`` (``seconds``: wall time
    from the start of collection to the task's last episode written)."""
    from prismatic.eval.metaworld.dataset import write_dataset

    unknown = [t for t in tasks if t not in TASK_INSTRUCTIONS]
    if unknown:
        raise ValueError(f"unknown task(s) {unknown}; tasks with instructions: {sorted(TASK_INSTRUCTIONS)}")
    counts = episode_counts(tasks, episodes_per_task)
    check_action_noise(action_noise)  # before any worker starts
    workers = max(1, min(workers or os.cpu_count() or 1, len(tasks)))
    stats = {task: {"episodes": 0, "steps": 0, "seconds": 0.0} for task in tasks}
    bar = progress_bar(total=sum(counts.values()), desc=f"expert episodes ({workers} workers)",
                       unit="episode")
    start = time.perf_counter()

    def episodes() -> Iterator[dict[str, Any]]:
        for task, episode in _parallel_episodes(tasks, counts, seed, size, camera, workers, action_noise):
            stats[task]["episodes"] += 1
            stats[task]["steps"] += len(episode["steps"]["action"])
            stats[task]["seconds"] = time.perf_counter() - start
            bar.set_postfix_str(task, refresh=False)  # update() redraws, with this postfix
            bar.update()
            yield episode

    with bar:
        path = write_dataset(episodes(), out, size=size, overwrite=overwrite, progress=False)  # one bar: this one
    for task, s in stats.items():
        print(f"{task}: {s['episodes']} episodes, {s['steps']} steps, done after {s['seconds']:.1f} s")
    print(f"wrote {path}")
    return stats
