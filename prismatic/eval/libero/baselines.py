"""The two reference rates every LIBERO-Object result here is printed beside: the scripted expert and a random
policy, on the same stored initial states as the policy under test.

Both act on state observations, so they run in LIBERO's camera-less environment (the same physics as the harness's,
about ten times faster a step), seeded once with the harness's seed, and start each episode as the harness does:
``set_init_state`` of the stored state, then the 10 settle steps. The random policy draws each action uniformly in
[-1, 1]^6 with a random gripper command (+-1), from a generator seeded by (task, initial state). Records go to an
``episodes.jsonl`` per baseline (:class:`~prismatic.eval.libero.results.EpisodeLog`), so a rerun resumes.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from prismatic.eval.libero.results import EPISODES_FILE, EpisodeLog, summarize

BASELINES = ("expert", "random")


def random_episode(env: Any, init_state: np.ndarray, rng: np.random.Generator, max_steps: int) -> tuple[bool, int]:
    """One episode of uniformly random actions from a stored state: ``(success, steps)``."""
    from prismatic.eval.libero.experts import start_from_state

    start_from_state(env, init_state)
    for step in range(1, max_steps + 1):
        action = np.concatenate([rng.uniform(-1.0, 1.0, 6), [rng.choice([-1.0, 1.0])]])
        _, _, done, _ = env.step(action.tolist())
        if done:
            return True, step
    return False, max_steps


def _job(job: tuple[str, str, int, tuple[int, ...], str]) -> list[dict[str, Any]]:
    """In a worker: one baseline on one task's initial states, appended to its log as each episode ends."""
    name, suite_name, task_index, inits, log_path = job
    from prismatic.eval.libero.experts import PickPlaceExpert, make_expert_env, run_expert_episode
    from prismatic.eval.libero.suites import ENV_SEED, LiberoSuite, max_steps_for

    task = LiberoSuite(suite_name).task(task_index)
    max_steps = max_steps_for(suite_name)
    log = EpisodeLog(log_path)
    env = make_expert_env(task)
    env.seed(ENV_SEED)  # as the harness seeds its environment, once, when built
    records = []
    try:
        for init in inits:
            if (task_index, init) in log:
                continue
            start = time.perf_counter()
            if name == "expert":
                result = run_expert_episode(env, PickPlaceExpert.for_instruction(task.instruction), 0, max_steps,
                                            init_state=task.init_states[init])
                success, steps = result.success, result.steps
            else:
                success, steps = random_episode(env, task.init_states[init],
                                                np.random.default_rng([task_index, init]), max_steps)
            record = {"suite": suite_name, "task": task_index, "instruction": task.instruction, "init_state": init,
                      "success": bool(success), "steps": int(steps),
                      "seconds": round(time.perf_counter() - start, 3)}
            log.append(record)
            records.append(record)
    finally:
        env.close()
    return records


def run_baselines(out_dir: str | Path, suite: str, tasks: Sequence[int], init_states: Sequence[int],
                  workers: int = 1, names: Sequence[str] = BASELINES) -> dict[str, dict[str, Any]]:
    """Each baseline of ``names`` on ``tasks`` x ``init_states`` (``workers`` processes, one job per baseline and
    task), resuming ``out_dir/<name>/episodes.jsonl``; returns ``{name: summary}`` over exactly those episodes."""
    unknown = [n for n in names if n not in BASELINES]
    if unknown:
        raise ValueError(f"unknown baselines {unknown}; known: {list(BASELINES)}")
    out = Path(out_dir)
    inits = tuple(int(i) for i in init_states)
    jobs = [(name, suite, int(t), inits, str(out / name / EPISODES_FILE)) for name in names for t in tasks]
    for name in names:
        (out / name).mkdir(parents=True, exist_ok=True)
    if workers <= 1:
        for job in jobs:
            _job(job)
    else:
        with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
            pool.map(_job, jobs, chunksize=1)
    wanted = {(int(t), i) for t in tasks for i in inits}
    return {name: summarize(r for k, r in EpisodeLog(out / name / EPISODES_FILE).records.items() if k in wanted)
            for name in names}
