"""Closed-loop evaluation on Meta-World's held-out goals, plus the results table and the training-curve plot.

Policy protocol: any object with ::

    act_batch(images: list[np.ndarray], instructions: list[str]) -> np.ndarray   # [B, 4] or chunks [B, K, 4]

where ``images`` are upright uint8 ``[H, W, 3]`` frames and the actions follow the dataset convention (xyz delta in
[-1, 1], gripper 1 = open, 0 = closed); the harness converts them with :func:`~.env.to_env_action`. An in-process
VLA wrapper and a remote client of the policy server both fit (:mod:`prismatic.eval.policies`). Optional inputs
are asked for with attributes, and only then rendered and passed as keyword arguments:

- ``needs_wrist = True``: ``wrist_images=`` (uint8 ``[H, W, 3]`` frames of the wrist camera, one per image;
  rendering them costs as much as the primary frames, so they are drawn only for a policy that asks);
- ``needs_proprio = True``: ``proprios=`` (float32 ``[B, 4]``, the raw state: hand xyz, gripper opening);
- ``needs_sim_state = True`` (the scripted expert baseline): ``sim_states=`` (float64 ``[B, 39]``).
- ``needs_image = False`` (the scripted expert, the random policy): the primary frames are not rendered (unless
  videos are asked for) and ``images`` holds ``None`` per episode; the episodes are the same, several times faster.

The harness keeps ``n_parallel_envs`` episodes running in lockstep and calls the policy once per step for all of
them (policy inference is the slow part); a finished episode's slot immediately starts the next one, across task
boundaries, so batches stay full. Episode ``i`` of a task runs on held-out goal ``i`` (``split="eval"``, see
:mod:`~.env`), so each task's episodes use distinct goals never used for training data.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional, Protocol, Sequence

import numpy as np
from PIL import Image

from prismatic.eval.metaworld.env import DEFAULT_CAMERA, MetaWorldEnv, instruction_for, to_env_action
from prismatic.serving.client import ChunkBuffer
from prismatic.util.progress import progress_bar

GIF_FRAME_MS = 40


class BatchPolicy(Protocol):
    """What :func:`evaluate` needs of a policy (see the module docstring for the optional inputs)."""

    def act_batch(self, images: list[Optional[np.ndarray]], instructions: list[str], **inputs: Any) -> np.ndarray:
        """``images`` are frames, or ``None`` each for a policy whose ``needs_image`` is ``False``."""


def _needs(policy: Any, what: str) -> bool:
    """Whether ``policy`` asks for input ``what`` (``wrist``, ``proprio``, ``sim_state``)."""
    return bool(getattr(policy, f"needs_{what}", False))


@dataclass
class _Episode:
    """One running episode in a harness slot."""

    task: str
    index: int
    obs: dict[str, np.ndarray]
    frames: Optional[list[np.ndarray]]
    length: int = 0
    rewards: list[float] = field(default_factory=list)
    #: the policy's chunks, holding the actions still to execute open-loop
    chunks: ChunkBuffer = field(default_factory=ChunkBuffer)


def _act(policy: BatchPolicy, observations: list[dict[str, np.ndarray]], instructions: list[str]) -> np.ndarray:
    images = [o.get("image") for o in observations]
    inputs: dict[str, Any] = {}
    if _needs(policy, "wrist"):
        inputs["wrist_images"] = [o["image_wrist"] for o in observations]
    if _needs(policy, "proprio"):
        inputs["proprios"] = np.stack([o["proprio"] for o in observations])
    if _needs(policy, "sim_state"):
        inputs["sim_states"] = np.stack([o["sim_state"] for o in observations])
    actions = np.asarray(policy.act_batch(images, instructions, **inputs), dtype=np.float32)
    if actions.ndim == 2:
        actions = actions[:, None]  # one action per query: a chunk of one
    if actions.ndim != 3 or actions.shape[0] != len(images) or actions.shape[2] != 4 or not np.all(np.isfinite(actions)):
        raise ValueError(f"the policy must return finite actions of shape {(len(images), 4)} or {(len(images), 'K', 4)}"
                         f" (chunks); got {actions.shape}")
    return actions


def _video_frame(obs: Mapping[str, np.ndarray]) -> np.ndarray:
    """The primary frame, with the wrist frame to its right when the observation has one."""
    if "image_wrist" in obs:
        return np.concatenate([obs["image"], obs["image_wrist"]], axis=1)
    return obs["image"]


def write_gif(frames: Sequence[np.ndarray], path: str | os.PathLike, frame_ms: int = GIF_FRAME_MS) -> Path:
    """Save uint8 ``[H, W, 3]`` frames as a looping GIF."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    first, *rest = [Image.fromarray(f) for f in frames]
    first.save(path, save_all=True, append_images=rest, duration=frame_ms, loop=0)
    return path


def _binomial_stderr(p: float, n: int) -> float:
    return math.sqrt(p * (1.0 - p) / n) if n else float("nan")


def evaluate(
    policy: BatchPolicy,
    tasks: Iterable[str],
    episodes_per_task: int = 20,
    max_steps: Optional[int] = None,
    seed: int = 0,
    video_dir: Optional[str | os.PathLike] = None,
    n_parallel_envs: int = 4,
    *,
    videos_per_task: int = 1,
    camera: str = DEFAULT_CAMERA,
    size: int = 128,
    results_path: Optional[str | os.PathLike] = None,
    progress: bool = True,
    execute_steps: Optional[int] = None,
    ensemble: bool = False,
) -> dict[str, Any]:
    """Run ``episodes_per_task`` held-out-goal episodes of each task; return (and optionally save) the results.

    ``max_steps`` caps every episode (default: the task's entry in :data:`~.env.DEFAULT_MAX_STEPS`). With
    ``video_dir``, the first ``videos_per_task`` successes *and* the first ``videos_per_task`` failures to finish
    of each task are saved as ``{task}_ep{index}_{success|failure}.gif``, so a video shows what goes wrong as
    well as what works. Results::

        {"tasks": {task: {"success_rate", "stderr", "episodes", "successes", "mean_episode_length",
                          "max_steps", "instruction", "videos", "per_episode": [{"goal_index", "success",
                          "length", "return"}]}},
         "mean_success_rate", "mean_success_stderr", "episodes_per_task", "seed", "wall_seconds"}

    ``stderr`` is the binomial standard error of a task's rate; the mean's is ``sqrt(sum stderr^2) / #tasks``.
    A policy that answers chunks ``[B, K, 4]`` has the first ``execute_steps`` (default: the policy's own
    ``execute_steps``, its checkpoint's setting, else all ``K``) actions of each chunk executed open-loop before the
    episode queries it again; ``ensemble`` executes at each step the mean of the
    predictions for it of the chunks that cover it (:class:`~prismatic.serving.client.ChunkBuffer`). For a policy
    that sees the wrist camera (``needs_wrist``), the envs render it too and the videos show it to the right of the
    primary view.
    """
    tasks = list(tasks)
    if execute_steps is None:
        execute_steps = getattr(policy, "execute_steps", None)
    wrist = _needs(policy, "wrist")
    primary = bool(getattr(policy, "needs_image", True)) or video_dir is not None  # frames unless it says not
    instructions = {task: instruction_for(task) for task in tasks}
    queue = deque((task, i) for task in tasks for i in range(episodes_per_task))
    outcomes: dict[str, list[dict[str, Any]]] = {task: [] for task in tasks}
    videos: dict[str, list[str]] = {task: [] for task in tasks}
    saved = {task: {"success": 0, "failure": 0} for task in tasks}
    limits: dict[str, int] = {}
    n_slots = max(1, min(n_parallel_envs, len(queue)))
    envs: list[Optional[MetaWorldEnv]] = [None] * n_slots
    running: list[Optional[_Episode]] = [None] * n_slots
    start_time = time.perf_counter()
    bar = progress_bar(total=len(queue), desc="evaluating", unit="episode", disable=not progress)

    def start_next(slot: int) -> None:
        if not queue:
            running[slot] = None
            return
        task, index = queue.popleft()
        env = envs[slot]
        if env is None or env.task != task:
            if env is not None:
                env.close()
            env = envs[slot] = MetaWorldEnv(
                task, split="eval", seed=seed, num_goals=episodes_per_task, camera=camera, size=size,
                max_steps=max_steps, wrist=wrist, primary=primary,
            )
            limits[task] = env.max_steps
        obs = env.reset(goal_index=index)
        record = video_dir is not None and min(saved[task].values()) < videos_per_task
        running[slot] = _Episode(task, index, obs, [_video_frame(obs)] if record else None,
                                 chunks=ChunkBuffer(execute_steps, ensemble))

    def finish(episode: _Episode, success: bool) -> None:
        outcomes[episode.task].append(
            {"goal_index": episode.index, "success": success, "length": episode.length,
             "return": float(np.sum(episode.rewards))}
        )
        outcome = "success" if success else "failure"
        if episode.frames is not None and saved[episode.task][outcome] < videos_per_task:
            saved[episode.task][outcome] += 1
            name = f"{episode.task}_ep{episode.index:02d}_{outcome}.gif"
            videos[episode.task].append(str(write_gif(episode.frames, Path(video_dir) / name)))
        bar.set_postfix_str(f"{episode.task} {sum(o['success'] for o in outcomes[episode.task])}/"
                            f"{len(outcomes[episode.task])}", refresh=False)
        bar.update()  # after the postfix, so the bar shows this episode's outcome

    try:
        for slot in range(n_slots):
            start_next(slot)
        while any(e is not None for e in running):
            live = [s for s, e in enumerate(running) if e is not None]
            ask = [s for s in live if running[s].chunks.needs_query]
            if ask:
                chunks = _act(policy, [running[s].obs for s in ask], [instructions[running[s].task] for s in ask])
                for slot, chunk in zip(ask, chunks):
                    running[slot].chunks.push(chunk)
            for slot in live:
                episode = running[slot]
                action = episode.chunks.pop()
                obs, reward, terminated, truncated, info = envs[slot].step(to_env_action(action))
                episode.obs, episode.length = obs, episode.length + 1
                episode.rewards.append(reward)
                if episode.frames is not None:
                    episode.frames.append(_video_frame(obs))
                if terminated or truncated:
                    finish(episode, bool(info["success"]))
                    start_next(slot)
    finally:
        bar.close()
        for env in envs:
            if env is not None:
                env.close()

    per_task: dict[str, Any] = {}
    for task in tasks:
        runs = sorted(outcomes[task], key=lambda o: o["goal_index"])
        successes = sum(o["success"] for o in runs)
        rate = successes / len(runs) if runs else float("nan")
        per_task[task] = {
            "success_rate": rate,
            "stderr": _binomial_stderr(rate, len(runs)),
            "episodes": len(runs),
            "successes": successes,
            "mean_episode_length": float(np.mean([o["length"] for o in runs])) if runs else float("nan"),
            "max_steps": limits.get(task),
            "instruction": instructions[task],
            "videos": videos[task],
            "per_episode": runs,
        }
    rates = [r["success_rate"] for r in per_task.values()]
    results = {
        "tasks": per_task,
        "mean_success_rate": float(np.mean(rates)) if rates else float("nan"),
        "mean_success_stderr": math.sqrt(sum(r["stderr"] ** 2 for r in per_task.values())) / max(len(rates), 1),
        "episodes_per_task": episodes_per_task,
        "seed": seed,
        "wall_seconds": time.perf_counter() - start_time,
    }
    if results_path is not None:
        Path(results_path).parent.mkdir(parents=True, exist_ok=True)
        Path(results_path).write_text(json.dumps(results, indent=2))
    return results


def format_results_table(results: Mapping[str, Any]) -> str:
    """A Markdown table of success rates (± standard error, episodes, mean length) per task and on average.

    ``results`` is one :func:`evaluate` result or ``{policy name: result}`` for several policies side by side
    (e.g. the VLA and the expert / random baselines); tasks missing from a policy's result show as ``-``.
    """
    columns = {"policy": results} if "tasks" in results else dict(results)
    tasks = list(dict.fromkeys(t for r in columns.values() for t in r["tasks"]))

    def cell(entry: Optional[Mapping[str, Any]]) -> str:
        if entry is None:
            return "-"
        return (f"{100 * entry['success_rate']:.0f}% ± {100 * entry['stderr']:.0f} "
                f"(n={entry['episodes']}, len {entry['mean_episode_length']:.0f})")

    lines = ["| task | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    for task in tasks:
        lines.append(f"| {task} | " + " | ".join(cell(r["tasks"].get(task)) for r in columns.values()) + " |")
    means = [f"**{100 * r['mean_success_rate']:.0f}% ± {100 * r['mean_success_stderr']:.0f}**"
             for r in columns.values()]
    lines.append("| **mean** | " + " | ".join(means) + " |")
    return "\n".join(lines)


def plot_training_curves(metrics_jsonl_path: str | os.PathLike, out_png: str | os.PathLike) -> Path:
    """Plot loss and action-token accuracy against step from a ``metrics.jsonl`` (one JSON object per line).

    Lines without ``step`` are skipped, and each curve uses the lines that have its key, so evaluation or
    bookkeeping records can share the file.
    """
    from matplotlib.figure import Figure  # the object API: no pyplot, no global backend switch

    records = [json.loads(line) for line in Path(metrics_jsonl_path).read_text().splitlines() if line.strip()]
    records = [r for r in records if "step" in r]
    fig = Figure(figsize=(10, 4), tight_layout=True)
    for ax, key, label in zip(fig.subplots(1, 2), ("loss", "action_accuracy"), ("loss", "action-token accuracy")):
        points = [(r["step"], r[key]) for r in records if r.get(key) is not None]
        if points:
            steps, values = zip(*points)
            ax.plot(steps, values)
        ax.set_xlabel("step")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    return out
