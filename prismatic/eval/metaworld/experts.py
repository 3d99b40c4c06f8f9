"""Baseline policies for Meta-World (the tasks' scripted experts, uniform random) and expert demonstrations.

Both policies follow the harness's policy protocol (:mod:`prismatic.eval.metaworld.evaluate`): ``act_batch``
returns ``[B, 4]`` actions in the dataset convention (xyz delta in [-1, 1], gripper 1 = open, 0 = closed). The
expert reads Meta-World's simulator state, so it sets ``needs_sim_state`` and takes ``sim_states``; it finds each
episode's task from its instruction (instructions are unique per task).
"""

from __future__ import annotations

import warnings
import zlib
from typing import Any, Iterator

import numpy as np

from prismatic.eval.metaworld.env import (
    DEFAULT_CAMERA,
    TASK_INSTRUCTIONS,
    MetaWorldEnv,
    from_env_action,
    import_metaworld,
)

_TASK_OF_INSTRUCTION = {instruction: task for task, instruction in TASK_INSTRUCTIONS.items()}


class ExpertPolicy:
    """Meta-World's scripted expert (``metaworld.policies``) of each task, batched."""

    needs_sim_state = True
    needs_image = False  # it acts on the simulator's state

    def __init__(self) -> None:
        self._policy_classes = import_metaworld().policies.ENV_POLICY_MAP
        self._experts: dict[str, Any] = {}

    def env_action(self, task: str, sim_state: np.ndarray) -> np.ndarray:
        """The expert's Meta-World action for one 39-D state, clipped to the action box as the env would."""
        if task not in self._experts:
            if task not in self._policy_classes:
                raise KeyError(f"Meta-World has no scripted expert for {task!r}")
            self._experts[task] = self._policy_classes[task]()
        with warnings.catch_warnings():  # the experts warn whenever a gain saturates the action; the env clips it
            warnings.simplefilter("ignore", UserWarning)
            action = self._experts[task].get_action(sim_state)
        return np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)

    def act_batch(self, images: list[np.ndarray], instructions: list[str], sim_states: np.ndarray) -> np.ndarray:
        """``[B, 4]`` dataset-convention actions for a batch of episodes (``images`` is unused)."""
        del images
        unknown = sorted({i for i in instructions if i not in _TASK_OF_INSTRUCTION})
        if unknown:
            raise KeyError(f"no Meta-World task has the instruction(s) {unknown}")
        return np.stack(
            [from_env_action(self.env_action(_TASK_OF_INSTRUCTION[i], s)) for i, s in zip(instructions, sim_states)]
        )


class RandomPolicy:
    """Uniform random actions: xyz in [-1, 1], gripper in [0, 1] (seeded)."""

    needs_image = False

    def __init__(self, seed: int = 0) -> None:
        self._rng = np.random.default_rng(seed)

    def act_batch(self, images: list[np.ndarray], instructions: list[str]) -> np.ndarray:
        n = len(images)
        xyz = self._rng.uniform(-1.0, 1.0, size=(n, 3))
        gripper = self._rng.uniform(0.0, 1.0, size=(n, 1))
        return np.concatenate([xyz, gripper], axis=1).astype(np.float32)


def check_action_noise(action_noise: float) -> float:
    """``action_noise`` if it is a valid standard deviation (>= 0), else a ``ValueError`` naming the flag."""
    if not action_noise >= 0:
        raise ValueError(f"--action-noise is a standard deviation, >= 0; got {action_noise}")
    return action_noise


def action_noise_rng(task: str, seed: int) -> np.random.Generator:
    """The generator of :func:`expert_episodes`' action noise for ``task`` on ``seed``'s training goals (one per
    task, so that a task's demonstrations do not depend on which worker collects it)."""
    return np.random.default_rng([seed, zlib.crc32(task.encode())])


def demonstration_goals(num_episodes: int) -> int:
    """Training goals drawn for ``num_episodes`` demonstrations: a fifth more (at least 5) to replace failures."""
    return num_episodes + max(5, num_episodes // 5)


def expert_rollout(env: MetaWorldEnv, expert: ExpertPolicy, goal: int, *, rng: np.random.Generator | None = None,
                   action_noise: float = 0.0) -> dict[str, Any] | None:
    """The expert's episode on ``env``'s training goal ``goal`` (laid out as :func:`expert_episodes` yields it), or
    None when it did not succeed. An episode depends only on the goal (and on ``rng``'s state with noise), not on
    which episodes the env ran before, so goals may be rolled out in any process and order."""
    task = env.task
    obs = env.reset(goal)
    images, wrist_images, states, actions, rewards = [], [], [], [], []
    success = False
    for _ in range(env.max_steps):
        action = expert.env_action(task, obs["sim_state"])
        images.append(obs["image"])
        if env.wrist:
            wrist_images.append(obs["image_wrist"])
        states.append(obs["proprio"])
        actions.append(action)
        if action_noise > 0:
            assert rng is not None, "action noise needs its generator (action_noise_rng)"
            action = action.copy()
            action[:3] = np.clip(action[:3] + rng.normal(0.0, action_noise, 3), -1.0, 1.0)
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        if terminated or truncated:
            success = bool(info["success"])
            break
    if not success:
        return None
    T = len(actions)
    observation = {"image": np.stack(images), "state": np.stack(states)}
    if env.wrist:
        observation["wrist_image"] = np.stack(wrist_images)
    return {
        "steps": {
            "observation": observation,
            "action": np.stack(actions),
            "language_instruction": np.array([env.instruction] * T),
            "reward": np.asarray(rewards, dtype=np.float32),
            "discount": np.ones(T, np.float32),
            "is_first": np.arange(T) == 0,
            "is_last": np.arange(T) == T - 1,
            "is_terminal": np.arange(T) == T - 1,
        },
        "episode_metadata": {"task": task, "goal_index": np.int32(goal), "mt1_seed": np.int32(env.mt1_seed)},
    }


def expert_episodes(
    task: str,
    num_episodes: int,
    *,
    seed: int = 0,
    size: int = 128,
    camera: str = DEFAULT_CAMERA,
    max_steps: int | None = None,
    wrist: bool = True,
    action_noise: float = 0.0,
) -> Iterator[dict[str, Any]]:
    """Roll out the scripted expert on ``num_episodes`` distinct *training* goals of ``task``; yield successes.

    Each episode is laid out for :func:`prismatic.vla.datasets.rlds.writer.write_rlds_dataset`: ``steps`` holds,
    per step ``t``, the frames and state *before* the action (``observation/image`` uint8 ``[T, size, size, 3]``,
    with ``wrist`` also ``observation/wrist_image`` from the wrist camera, ``observation/state`` float32
    ``[T, 4]``), the expert's Meta-World action for that state (``action`` float32 ``[T, 4]``, clipped, gripper
    +1 = close), ``reward``, ``language_instruction`` and the RLDS flags; the last step is terminal (the episode
    ended on success). Failed episodes are dropped; :func:`demonstration_goals` goals are drawn to replace them,
    and a ``RuntimeError`` says so if that is not enough.

    ``action_noise`` > 0 executes the expert's xyz action plus Gaussian noise of that standard deviation (clipped to
    the action box; the gripper as the expert says) while recording the expert's own action as the label, so that
    the demonstrations visit states a little off the expert's path and show how it gets back (DART, Laskey et al.
    2017). The noise is seeded by ``seed`` and the task, one stream through the goals in order, so a collection
    repeats.
    """
    check_action_noise(action_noise)
    expert = ExpertPolicy()
    rng = action_noise_rng(task, seed)
    num_goals = demonstration_goals(num_episodes)
    kept = 0
    with MetaWorldEnv(task, split="train", seed=seed, num_goals=num_goals, camera=camera, size=size,
                      max_steps=max_steps, wrist=wrist) as env:
        for goal in range(num_goals):
            if kept == num_episodes:
                return
            episode = expert_rollout(env, expert, goal, rng=rng, action_noise=action_noise)
            if episode is not None:
                kept += 1
                yield episode
    if kept < num_episodes:
        raise RuntimeError(f"the {task} expert succeeded on only {kept} of {num_goals} training goals; "
                           f"{num_episodes} successful episodes were asked for")
