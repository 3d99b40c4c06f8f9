"""Collect scripted LIBERO-Object demonstrations (:mod:`prismatic.eval.libero.experts`) as the RLDS dataset
``libero_object_scripted`` (:mod:`prismatic.eval.libero.dataset`), in parallel over the cores.

Command line: ``python scripts/collect_libero.py --out DATA_DIR [--episodes-per-task 20] [--size 128] ...``; in
code: :func:`collect`. Demonstration ``k`` of task ``t`` starts from random placement ``placement_seed(seed, k)``
(LIBERO's own sampler, ``env.reset()`` under a seed), never from the benchmark's stored initial states, which stay
for evaluation; a placement whose episode fails is replaced by the next one of that demonstration's own sequence
(:func:`placement_seeds`), so the dataset does not depend on the number of workers.

What is recorded is what the harness will show a policy (:func:`record_step`): both cameras rotated by 180 degrees
and JPEG-encoded as :func:`~prismatic.eval.libero.preprocess.jpeg_resize` encodes them, the 8-D state of
:func:`~prismatic.eval.libero.preprocess.robot_state`, and the expert's 7-D action in LIBERO's convention. The 10
settle steps are not recorded (the harness does not show them to a policy), and no-op steps (no motion, gripper
unchanged) are dropped as the release's ``regenerate_libero_dataset.py`` drops them (:func:`drop_noops`).

Rollouts are CPU-bound (physics and software rendering), one core each: ``workers`` processes (default: one per
core) each take one demonstration at a time and keep one environment per task; the writer receives them in task
and demonstration order.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from typing import Any, Iterator, Mapping, Optional, Sequence

import numpy as np

from prismatic.eval.libero.preprocess import PRIMARY_CAMERA, WRIST_CAMERA, robot_state
from prismatic.util.progress import progress_bar

SUITE = "libero_object"
#: the camera size of the collected frames and of the evaluation that must match them (the tiny VLA reads 112 px)
DEFAULT_SIZE = 128
#: placements tried per demonstration before the collection gives up on it (the experts succeed 500 / 500)
MAX_TRIES = 5
#: the release's no-op threshold (``regenerate_libero_dataset.py``): motion norm below it and gripper unchanged
NOOP_THRESHOLD = 1e-4


def placement_seeds(seed: int, demo: int, tries: int = MAX_TRIES) -> list[int]:
    """The placements demonstration ``demo`` of collection ``seed`` tries in turn: ``seed * 100_000 + demo``, then
    ``+ 10_000``, ... (distinct across demonstrations and collection seeds for up to 10,000 demonstrations)."""
    return [seed * 100_000 + try_ * 10_000 + demo for try_ in range(tries)]


def noop_mask(actions: np.ndarray, threshold: float = NOOP_THRESHOLD) -> np.ndarray:
    """bool ``[T]``: the release's no-op test per step: the motion part (all but the gripper) has norm below
    ``threshold`` and the gripper command equals the previous step's (the first step only needs to be still)."""
    actions = np.asarray(actions, dtype=np.float64)
    still = np.linalg.norm(actions[:, :-1], axis=-1) < threshold
    previous = np.concatenate([actions[:1, -1], actions[:-1, -1]])
    return still & (actions[:, -1] == previous)


def encode_frames(frames: np.ndarray) -> list[bytes]:
    """uint8 ``[T, H, W, 3]`` -> T JPEG files, encoded by the TensorFlow call with the settings the LIBERO harness
    uses on its frames (:func:`~prismatic.eval.libero.preprocess.jpeg_resize`), so that the stored bytes decode to
    what the harness would feed the model's resize."""
    from prismatic.vla.datasets.pipeline.tf_setup import hide_gpus_from_tensorflow, tf

    hide_gpus_from_tensorflow()
    return [tf.image.encode_jpeg(np.ascontiguousarray(frame)).numpy() for frame in frames]


def record_step(obs: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """One observation as stored: both frames rotated by 180 degrees (as the harness rotates them), the 8-D state
    and the arm's joint positions."""
    return {"image": np.ascontiguousarray(np.asarray(obs[PRIMARY_CAMERA], dtype=np.uint8)[::-1, ::-1]),
            "wrist_image": np.ascontiguousarray(np.asarray(obs[WRIST_CAMERA], dtype=np.uint8)[::-1, ::-1]),
            "state": robot_state(obs).astype(np.float32),
            "joint_state": np.asarray(obs["robot0_joint_pos"], dtype=np.float32)}


def drop_noops(steps: list[dict[str, np.ndarray]], actions: list[np.ndarray]) -> tuple[dict[str, np.ndarray],
                                                                                        np.ndarray, int]:
    """The recorded steps without the no-ops: ``(observations stacked per key, actions [T, 7], steps dropped)``."""
    acts = np.stack(actions).astype(np.float32)
    keep = ~noop_mask(acts)
    obs = {key: np.stack([s[key] for s in steps])[keep] for key in steps[0]}
    return obs, acts[keep], int((~keep).sum())


def build_episode(obs: Mapping[str, np.ndarray], actions: np.ndarray, instruction: str, task_index: int,
                  placement: int, dropped: int) -> dict[str, Any]:
    """An episode for :func:`~prismatic.eval.libero.dataset.write_dataset` (frames JPEG-encoded here, in the
    worker, not in the one writer process)."""
    n = len(actions)
    return {"steps": {"observation": {"image": encode_frames(obs["image"]),
                                      "wrist_image": encode_frames(obs["wrist_image"]),
                                      "state": obs["state"], "joint_state": obs["joint_state"]},
                      "action": actions, "language_instruction": [instruction] * n,
                      "is_terminal": np.arange(n) == n - 1},
            "episode_metadata": {"task_index": task_index, "placement_seed": placement, "noops_dropped": dropped,
                                 "instruction": instruction}}


def record_demonstration(env: Any, task: Any, placements: Sequence[int], action_noise: float = 0.0,
                         noise_seed: Optional[Sequence[int]] = None) -> Optional[dict[str, Any]]:
    """The first successful expert episode over ``placements`` (each an ``env.reset()`` seed) as a dataset
    episode, or None when every one failed. ``action_noise``: see
    :func:`~prismatic.eval.libero.experts.run_expert_episode` (its generator seeded with ``noise_seed`` and the
    placement)."""
    from prismatic.eval.libero.experts import PickPlaceExpert, run_expert_episode

    expert = PickPlaceExpert.for_instruction(task.instruction)
    for placement in placements:
        steps: list[dict[str, np.ndarray]] = []
        actions: list[np.ndarray] = []

        def on_step(obs: dict[str, Any], action: np.ndarray) -> None:
            steps.append(record_step(obs))
            actions.append(np.asarray(action, dtype=np.float32))

        rng = np.random.default_rng([*(noise_seed or ()), placement]) if action_noise > 0 else None
        result = run_expert_episode(env, expert, placement, on_step=on_step, action_noise=action_noise, rng=rng)
        if result.success:
            obs, acts, dropped = drop_noops(steps, actions)
            return build_episode(obs, acts, task.instruction, task.index, placement, dropped)
    return None


#: a worker's suite and environments (one per task), kept across its jobs
_SUITES: dict[str, Any] = {}
_ENVS: dict[tuple[str, int, int], Any] = {}


def _worker_job(job: tuple[str, int, int, int, int, float, float]) -> tuple[int, int, Optional[dict[str, Any]], float]:
    """In a worker process: demonstration ``demo`` of task ``task_index`` (one environment per task, kept)."""
    suite_name, task_index, demo, seed, size, action_noise, arm_start_noise = job
    from prismatic.eval.libero.experts import make_expert_env, set_arm_start_noise
    from prismatic.eval.libero.suites import LiberoSuite

    start = time.perf_counter()
    if suite_name not in _SUITES:
        _SUITES[suite_name] = LiberoSuite(suite_name)
    task = _SUITES[suite_name].task(task_index)
    key = (suite_name, task_index, size)
    if key not in _ENVS:
        _ENVS[key] = make_expert_env(task, camera_size=size)
    set_arm_start_noise(_ENVS[key], arm_start_noise)
    episode = record_demonstration(_ENVS[key], task, placement_seeds(seed, demo), action_noise,
                                   noise_seed=(seed, task_index, demo))
    return task_index, demo, episode, time.perf_counter() - start


def demonstrations(tasks: Sequence[int], episodes_per_task: int, seed: int, size: int, workers: int,
                   action_noise: float = 0.0, suite: str = SUITE,
                   arm_start_noise: float = 0.0) -> Iterator[tuple[int, dict[str, Any], float]]:
    """Yield ``(task_index, episode, seconds)`` in task and demonstration order, rolled out by ``workers``
    processes (one: in this process). ``arm_start_noise``: the arm's start noise (radians, see
    :data:`~prismatic.eval.libero.experts.ARM_START_NOISE`)."""
    jobs = [(suite, t, k, seed, size, action_noise, arm_start_noise) for t in tasks for k in range(episodes_per_task)]

    def check(item: tuple[int, int, Optional[dict[str, Any]], float]) -> tuple[int, dict[str, Any], float]:
        task_index, demo, episode, seconds = item
        if episode is None:
            raise RuntimeError(f"the expert failed task {task_index} on all of demonstration {demo}'s placements "
                               f"{placement_seeds(seed, demo)}; the experts succeed 500 / 500 on random placements, "
                               f"so check the LIBERO install (scripts/libero_experts.py)")
        return task_index, episode, seconds

    if workers <= 1:
        for job in jobs:
            yield check(_worker_job(job))
        return
    with mp.get_context("spawn").Pool(workers) as pool:  # spawn: no fork of TensorFlow / GL state
        for item in pool.imap(_worker_job, jobs, chunksize=1):
            yield check(item)


def collect(out: str | os.PathLike, episodes_per_task: int, *, tasks: Optional[Sequence[int]] = None,
            size: int = DEFAULT_SIZE, seed: int = 0, workers: Optional[int] = None, action_noise: float = 0.0,
            overwrite: bool = False, arm_start_noise: float = 0.0) -> dict[str, Any]:
    """Collect and write the dataset under ``out``; returns per-task ``{"episodes", "steps", "noops_dropped",
    "seconds"}`` (``seconds``: rollout time summed over workers) and the wall ``minutes``. ``arm_start_noise``: each
    demonstration starts the arm at its rest pose plus N(0, ``arm_start_noise``) radians per joint, as the benchmark's
    stored initial states do at :data:`~prismatic.eval.libero.experts.ARM_START_NOISE` (0: always the rest pose)."""
    from prismatic.eval.libero.dataset import write_dataset
    from prismatic.eval.libero.suites import LiberoSuite

    if episodes_per_task < 1:
        raise ValueError(f"episodes_per_task must be >= 1, got {episodes_per_task}")
    if action_noise < 0:
        raise ValueError(f"action_noise is a standard deviation, >= 0; got {action_noise}")
    if arm_start_noise < 0:
        raise ValueError(f"arm_start_noise is a standard deviation in radians, >= 0; got {arm_start_noise}")
    n_tasks = LiberoSuite(SUITE).n_tasks
    tasks = list(range(n_tasks)) if tasks is None else list(tasks)
    bad = [t for t in tasks if not 0 <= t < n_tasks]
    if bad:
        raise ValueError(f"tasks {bad} are outside {SUITE}'s tasks 0..{n_tasks - 1}")
    workers = max(1, min(workers or os.cpu_count() or 1, len(tasks) * episodes_per_task))
    stats = {t: {"episodes": 0, "steps": 0, "noops_dropped": 0, "seconds": 0.0} for t in tasks}
    bar = progress_bar(total=len(tasks) * episodes_per_task, desc=f"LIBERO expert episodes ({workers} workers)",
                       unit="episode")
    start = time.perf_counter()

    def episodes() -> Iterator[dict[str, Any]]:
        for task_index, episode, seconds in demonstrations(tasks, episodes_per_task, seed, size, workers,
                                                            action_noise, arm_start_noise=arm_start_noise):
            s = stats[task_index]
            s["episodes"] += 1
            s["steps"] += len(episode["steps"]["action"])
            s["noops_dropped"] += int(episode["episode_metadata"]["noops_dropped"])
            s["seconds"] += seconds
            bar.update()
            yield episode

    with bar:
        path = write_dataset(episodes(), out, size=size, overwrite=overwrite, progress=False)
    minutes = (time.perf_counter() - start) / 60
    for t, s in stats.items():
        print(f"task {t}: {s['episodes']} episodes, {s['steps']} steps, {s['noops_dropped']} no-ops dropped")
    print(f"wrote {path} in {minutes:.1f} min")
    return {"tasks": {str(t): s for t, s in stats.items()}, "minutes": minutes, "path": str(path),
            "workers": workers, "size": size, "seed": seed, "action_noise": action_noise, "arm_start_noise": arm_start_noise,
            "episodes_per_task": episodes_per_task}
