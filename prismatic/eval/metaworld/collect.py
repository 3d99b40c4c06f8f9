"""Collect Meta-World scripted-expert demonstrations as the RLDS dataset ``metaworld_mt``.

Command line: ``python scripts/collect_metaworld.py --out DATA_DIR [--tasks ...] [--episodes-per-task 100] ...``;
in code: ``collect(DATA_DIR, tasks, episodes_per_task, size=, seed=, camera=, overwrite=, workers=,
action_noise=)``, where ``episodes_per_task`` is one count for every task or a ``{task: count}`` mapping
(``--task-episodes TASK=N``), e.g. to give a task with short demonstrations as many transitions as the others, and
``action_noise`` (``--action-noise``) perturbs the executed actions while the expert's own are recorded
(:func:`prismatic.eval.metaworld.experts.expert_episodes`).

Runs each task's scripted expert on distinct *training* goals (MT1 seed ``2 * seed``; evaluation uses the
held-out goals of ``2 * seed + 1``), ending episodes on success, keeps the successful ones, and writes
``DATA_DIR/metaworld_mt/<DATASET_VERSION>`` (layout: :mod:`prismatic.eval.metaworld.dataset`: the primary and
the wrist frames, the state, the action). To train on it, use DATA_DIR as the data root and name
``prismatic.eval.metaworld.dataset`` in the trainer's ``--data.dataset_modules``.

Rollouts are CPU-bound (physics and software rendering, one core each), so goals are rolled out in ``workers``
processes at once (default: one per core), one goal per job, so that no worker idles while another finishes a
task; the episodes reach the writer in task and goal order, so the dataset does not depend on the number of
workers (tests compare one worker's with two's, and two's with
:func:`~prismatic.eval.metaworld.experts.expert_episodes` in one process).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue as queue_lib
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

from prismatic.eval.metaworld.env import DEFAULT_CAMERA, TASK_INSTRUCTIONS
from prismatic.eval.metaworld.experts import check_action_noise, demonstration_goals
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


@dataclass
class _TaskPlan:
    """Which of one task's training goals to roll out next, and its finished goals in order.

    Goals are handed out in order, only while the successes so far plus the successes still possible from the jobs
    in flight fall short of ``needed``: the goals rolled out are exactly those a single process going through them
    in order would roll out (none past its stopping point), and :meth:`ready` gives the first ``needed`` successes
    in goal order, so the dataset does not depend on the number of workers or on which finishes first.
    """

    task: str
    needed: int
    num_goals: int
    next_goal: int = 0
    successes: int = 0
    pending: int = 0  # successes the jobs in flight may still deliver
    emitted: int = 0
    next_emit: int = 0
    finished: dict[int, Any] = field(default_factory=dict)  # goal -> episode, or None for a failed goal

    def wants_goals(self) -> bool:
        return self.successes + self.pending < self.needed and self.next_goal < self.num_goals

    def take(self, whole_task: bool) -> tuple[list[int], int]:
        """The next job's goals and its quota: one goal, or (``whole_task``) every goal left until enough."""
        if whole_task:
            goals, quota = list(range(self.next_goal, self.num_goals)), self.needed - self.successes - self.pending
        else:
            goals, quota = [self.next_goal], 1
        self.next_goal = goals[-1] + 1
        self.pending += quota
        return goals, quota

    def finish_goal(self, goal: int, episode: Any) -> None:
        self.finished[goal] = episode
        if episode is not None:
            self.successes += 1
            self.pending -= 1

    def finish_job(self, undelivered: int) -> None:
        """A job ended; ``undelivered`` of its quota did not come (its goals failed or ran out)."""
        self.pending -= undelivered

    def ready(self) -> Iterator[dict[str, Any]]:
        """The next successes in goal order whose earlier goals have all finished, up to ``needed``."""
        while self.emitted < self.needed and self.next_emit in self.finished:
            episode = self.finished.pop(self.next_emit)
            self.next_emit += 1
            if episode is not None:
                self.emitted += 1
                yield episode

    @property
    def done(self) -> bool:
        return self.emitted == self.needed

    def exhausted(self) -> bool:
        """Every goal was rolled out and finished, and there were not enough successes."""
        return not self.done and self.next_emit == self.num_goals and self.pending == 0


def _rollout_worker(jobs: Any, results: Any, seed: int, size: int, camera: str, action_noise: float) -> None:
    """Worker process: for each job ``(task, num_goals, goals, quota)`` from ``jobs`` (None: stop), roll out its goals
    in order until ``quota`` successes; put ``(task, goal, episode or None)`` per goal, then ``(task, None,
    undelivered)``. One env per task, kept for the worker's next jobs of that task."""
    from prismatic.eval.metaworld.env import MetaWorldEnv
    from prismatic.eval.metaworld.experts import ExpertPolicy, action_noise_rng, expert_rollout
    from prismatic.vla.datasets.rlds.writer import encode_png_frames  # the writers import TensorFlow: only here

    envs: dict[str, MetaWorldEnv] = {}
    expert, task = ExpertPolicy(), None
    try:
        while (job := jobs.get()) is not None:
            task, num_goals, goals, quota = job
            if task not in envs:
                envs[task] = MetaWorldEnv(task, split="train", seed=seed, num_goals=num_goals, camera=camera,
                                          size=size, wrist=True)
            rng = action_noise_rng(task, seed) if action_noise > 0 else None  # whole-task jobs: one stream
            kept = 0
            for goal in goals:
                if kept == quota:
                    break
                episode = expert_rollout(envs[task], expert, goal, rng=rng, action_noise=action_noise)
                if episode is not None:
                    kept += 1
                    obs = episode["steps"]["observation"]
                    for key in ("image", "wrist_image"):  # here, in parallel, not in the one writer process
                        obs[key] = encode_png_frames(obs[key])
                results.put((task, goal, episode))
            results.put((task, None, quota - kept))
    except BaseException as exc:  # hand the failure to the parent, which re-raises it
        results.put((None, None, RuntimeError(f"collecting {task} failed: {exc!r}")))
    finally:
        for env in envs.values():
            env.close()


def _ordered_episodes(plans: list[_TaskPlan], whole_task: bool, capacity: int, submit: Callable[[tuple], None],
                      receive: Callable[[], tuple[str, int | None, Any]]) -> Iterator[tuple[str, dict[str, Any]]]:
    """The scheduler: ``submit`` jobs ``(task, num_goals, goals, quota)`` in task and goal order, at most ``capacity``
    in flight; ``receive`` the workers' ``(task, goal, episode or None)`` and ``(task, None, undelivered)``
    messages in any order; yield ``(task, episode)`` in task and goal order."""
    by_task = {p.task: p for p in plans}
    in_flight, current = 0, 0
    while current < len(plans):
        for plan in plans:  # earlier tasks first, so that the writer is never kept waiting for long
            while in_flight < capacity and plan.wants_goals():
                goals, quota = plan.take(whole_task)
                submit((plan.task, plan.num_goals, goals, quota))
                in_flight += 1
        task, goal, item = receive()
        if goal is None:
            by_task[task].finish_job(item)
            in_flight -= 1
        else:
            by_task[task].finish_goal(goal, item)
        while current < len(plans):
            plan = plans[current]
            for episode in plan.ready():
                yield plan.task, episode
            if plan.done:
                current += 1
            elif plan.exhausted():
                raise RuntimeError(f"the {plan.task} expert succeeded on only {plan.successes} of {plan.num_goals} "
                                   f"training goals; {plan.needed} successful episodes were asked for")
            else:
                break


def _parallel_episodes(tasks: list[str], episodes_per_task: int | Mapping[str, int], seed: int, size: int,
                       camera: str, workers: int, action_noise: float = 0.0
                       ) -> Iterator[tuple[str, dict[str, Any]]]:
    """Yield ``(task, episode)`` in task and goal order while ``workers`` processes roll out goals concurrently.

    Jobs are single goals, so the workers stay busy until the last task's last goals (whole tasks per worker left
    one idle for a third of a three-task collection). With ``action_noise`` a job is a whole task instead: its
    noise is one stream through the task's goals in order.
    """
    counts = episode_counts(tasks, episodes_per_task)
    plans = [_TaskPlan(t, counts[t], demonstration_goals(counts[t])) for t in tasks]
    ctx = mp.get_context("spawn")  # no fork of a process that may hold TensorFlow / GL state
    jobs, results = ctx.Queue(), ctx.Queue()  # unbounded: workers ahead of the writer must not block
    procs = [ctx.Process(target=_rollout_worker, args=(jobs, results, seed, size, camera, action_noise), daemon=True)
             for _ in range(workers)]

    def receive() -> tuple[str, int | None, Any]:
        while True:
            try:
                task, goal, item = results.get(timeout=10)
            except queue_lib.Empty:
                dead = [p.exitcode for p in procs if not p.is_alive()]
                if dead:  # died without a word (e.g. a crash in the renderer)
                    raise RuntimeError(f"a demonstration worker exited with code {dead[0]}") from None
                continue
            if isinstance(item, BaseException):
                raise item
            return task, goal, item

    try:
        for proc in procs:
            proc.start()
        yield from _ordered_episodes(plans, action_noise > 0, 2 * workers, jobs.put, receive)
        for _ in procs:
            jobs.put(None)
        for proc in procs:
            proc.join(timeout=30)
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
    workers = max(1, min(workers or os.cpu_count() or 1, sum(counts.values())))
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
