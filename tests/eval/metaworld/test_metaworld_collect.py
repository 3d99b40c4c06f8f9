"""prismatic.eval.metaworld.collect writes a real RLDS dataset (primary and wrist frames, state, actions) that tfds,
the registered transform and the training pipeline read back."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import tensorflow_datasets as tfds

from prismatic.eval.metaworld.collect import collect, episode_counts, parse_task_episodes
from prismatic.eval.metaworld.dataset import DATASET_CONFIG, DATASET_NAME, DATASET_VERSION, metaworld_transform
from prismatic.eval.metaworld.env import TASK_INSTRUCTIONS, from_env_action
from prismatic.vla.datasets.pipeline import schema
from prismatic.vla.datasets.rlds import reader
from prismatic.vla.datasets.oxe.registry import OXE_DATASET_CONFIGS, OXE_STANDARDIZATION_TRANSFORMS

TASKS = ["reach-v3", "button-press-topdown-v3"]
COUNTS = {"reach-v3": 1, "button-press-topdown-v3": 3}  # a count per task, as --task-episodes gives


def _collect(out: Path, workers: int) -> dict:
    return collect(out, TASKS, COUNTS, workers=workers)


def _episodes(data_dir: Path) -> list[dict]:
    builder = tfds.builder(DATASET_NAME, data_dir=str(data_dir))  # a fresh reader of the files on disk
    return [{"task": ep["episode_metadata"]["task"].decode(), "goal": int(ep["episode_metadata"]["goal_index"]),
             "steps": list(ep["steps"])}
            for ep in tfds.as_numpy(builder.as_dataset(split="train", shuffle_files=False))]


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("metaworld_rlds")
    stats = _collect(out, workers=2)  # both tasks at once, in two processes
    assert [stats[t]["episodes"] for t in TASKS] == [1, 3]
    return out


def test_task_episodes_override_one_count() -> None:
    assert parse_task_episodes([], TASKS, 100) == {"reach-v3": 100, "button-press-topdown-v3": 100}
    assert parse_task_episodes(["button-press-topdown-v3=135"], TASKS, 100) == {
        "reach-v3": 100, "button-press-topdown-v3": 135}
    assert episode_counts(TASKS, 7) == {"reach-v3": 7, "button-press-topdown-v3": 7}
    with pytest.raises(ValueError, match="takes TASK=N"):
        parse_task_episodes(["button-press-topdown-v3:135"], TASKS, 100)
    with pytest.raises(ValueError, match="'drawer-open-v3', which is not one of the tasks"):
        parse_task_episodes(["drawer-open-v3=5"], TASKS, 100)
    with pytest.raises(ValueError, match="at least one demonstration"):
        parse_task_episodes(["reach-v3=0"], TASKS, 100)
    with pytest.raises(ValueError, match=r"missing \['button-press-topdown-v3'\]"):
        episode_counts(TASKS, {"reach-v3": 3})


@pytest.mark.slow  # a second full collection (about 45 s)
def test_one_worker_writes_the_same_dataset_as_two(data_dir: Path, tmp_path: Path) -> None:
    _collect(tmp_path, workers=1)
    parallel, serial = _episodes(data_dir), _episodes(tmp_path)
    assert [ep["task"] for ep in parallel] == [ep["task"] for ep in serial]  # tfds orders by key: same keys
    for a, b in zip(parallel, serial):
        assert len(a["steps"]) == len(b["steps"])
        for sa, sb in zip(a["steps"], b["steps"]):
            np.testing.assert_array_equal(sa["observation"]["image"], sb["observation"]["image"])
            np.testing.assert_array_equal(sa["observation"]["wrist_image"], sb["observation"]["wrist_image"])
            np.testing.assert_array_equal(sa["action"], sb["action"])


def test_dataset_reads_back_with_the_rlds_layout(data_dir: Path) -> None:
    builder = tfds.builder(DATASET_NAME, data_dir=str(data_dir))
    assert str(builder.info.version) == DATASET_VERSION == "1.1.0" and builder.info.splits["train"].num_examples == 4
    seen_tasks = []
    for episode in tfds.as_numpy(builder.as_dataset(split="train")):
        steps = list(episode["steps"])
        first, last = steps[0], steps[-1]
        assert first["observation"]["image"].shape == (128, 128, 3) and first["observation"]["image"].dtype == np.uint8
        wrist = first["observation"]["wrist_image"]
        assert wrist.shape == (128, 128, 3) and wrist.dtype == np.uint8
        assert not np.array_equal(wrist, first["observation"]["image"])
        assert first["observation"]["state"].shape == (4,) and first["action"].shape == (4,)
        assert np.all(np.abs(np.stack([s["action"] for s in steps])) <= 1.0)
        assert first["is_first"] and last["is_last"] and last["is_terminal"] and not first["is_last"]
        task = episode["episode_metadata"]["task"].decode()
        assert first["language_instruction"].decode() == TASK_INSTRUCTIONS[task]
        seen_tasks.append(task)
    assert sorted(seen_tasks) == sorted(t for t, n in COUNTS.items() for _ in range(n))


def test_registered_transform_gives_4d_actions_with_openvla_gripper(data_dir: Path) -> None:
    assert OXE_STANDARDIZATION_TRANSFORMS[DATASET_NAME] is metaworld_transform
    assert OXE_DATASET_CONFIGS[DATASET_NAME]["action_normalization_mask"] == [True, True, True, False]
    builder = reader.load_builder(DATASET_NAME, data_dir)
    raw = [np.stack([s["action"] for s in ep["steps"]]) for ep in tfds.as_numpy(builder.as_dataset(split="train"))]
    standardized = schema.read_standardized_trajectories(
        reader.RLDSSource(builder), "train", DATASET_NAME, DATASET_CONFIG, metaworld_transform, shuffle=False, seed=0
    )
    for traj, raw_action in zip(standardized.as_numpy_iterator(), raw):
        action = traj["action"]
        assert action.dtype == np.float32 and action.shape == (len(raw_action), 4)
        np.testing.assert_allclose(action, from_env_action(raw_action), atol=1e-6)
        assert traj["observation"]["proprio"].shape == (len(raw_action), 4)
        assert set(np.unique(action[:, 3])) <= {0.0, 0.5, 1.0}


def test_pipeline_reads_the_wrist_frames_as_image_wrist(data_dir: Path, tmp_path: Path) -> None:
    """The trainer's data stream with ``camera_views=(primary, wrist)``: camera ``wrist`` is the recorded
    ``wrist_image`` (decoded, resized like the primary), ``proprio`` the normalized 4-D state."""
    from prismatic.vla.datasets.datasets import RLDSDataset

    assert DATASET_CONFIG["image_obs_keys"]["wrist"] == "wrist_image"
    dataset = RLDSDataset(data_dir, DATASET_NAME, None, resize_resolution=(32, 32), shuffle_buffer_size=10,
                          camera_views=("primary", "wrist"), statistics_cache_dir=tmp_path,
                          traj_read_threads=1, traj_transform_threads=1, frame_transform_threads=1)
    obs = next(iter(dataset))["observation"]
    primary, wrist = obs["image_primary"], obs["image_wrist"]
    assert primary.shape[-3:] == wrist.shape[-3:] == (32, 32, 3) and wrist.dtype == np.uint8
    assert np.abs(primary.astype(int) - wrist.astype(int)).mean() > 10
    assert obs["proprio"].shape[-1] == 4 and np.abs(obs["proprio"]).max() <= 1.0


def test_action_noise_executes_perturbed_actions_and_records_the_experts() -> None:
    """With ``action_noise`` the episode visits other states than the plain expert's, and replaying it (recorded
    action + the task's seeded noise on xyz) from the same goal reproduces its states step for step, with the
    expert's own action for every visited state as the label."""
    from prismatic.eval.metaworld.env import MetaWorldEnv
    from prismatic.eval.metaworld.experts import ExpertPolicy, action_noise_rng, expert_episodes

    task, sigma = "button-press-topdown-v3", 0.3
    kwargs = dict(seed=5, size=32, wrist=False)
    (plain,) = expert_episodes(task, 1, **kwargs)
    (noisy,) = expert_episodes(task, 1, action_noise=sigma, **kwargs)
    (again,) = expert_episodes(task, 1, action_noise=sigma, **kwargs)
    np.testing.assert_array_equal(noisy["steps"]["action"], again["steps"]["action"])  # seeded: it repeats
    n = min(len(plain["steps"]["action"]), len(noisy["steps"]["action"]))
    assert np.abs(plain["steps"]["observation"]["state"][:n] - noisy["steps"]["observation"]["state"][:n]).max() > 1e-3

    expert, rng = ExpertPolicy(), action_noise_rng(task, 5)
    states, labels = noisy["steps"]["observation"]["state"], noisy["steps"]["action"]
    goal = int(noisy["episode_metadata"]["goal_index"])
    executed_off_label = []
    with MetaWorldEnv(task, split="train", seed=5, num_goals=6, size=32, wrist=False) as env:
        obs = env.reset(goal)
        for t, label in enumerate(labels):
            np.testing.assert_allclose(obs["proprio"], states[t], atol=1e-6)
            np.testing.assert_array_equal(expert.env_action(task, obs["sim_state"]), label)
            executed = label.copy()
            executed[:3] = np.clip(label[:3] + rng.normal(0.0, sigma, 3), -1.0, 1.0)
            executed_off_label.append(np.abs(executed - label).max())
            obs, _, terminated, _, info = env.step(executed)
        assert terminated and info["success"]
    assert np.mean(executed_off_label) > 0.1  # the executed actions really were perturbed
    with pytest.raises(ValueError, match="standard deviation"):
        next(expert_episodes(task, 1, action_noise=-0.1, **kwargs))


def test_the_collected_episodes_are_the_experts_first_successes_in_goal_order(data_dir: Path) -> None:
    """Two workers split button-press-topdown's goals between them; the dataset still holds exactly the episodes
    one process rolling the goals out in order gives (the env's episode depends on the goal alone)."""
    from prismatic.eval.metaworld.experts import expert_episodes

    collected = sorted((ep for ep in _episodes(data_dir) if ep["task"] == "button-press-topdown-v3"),
                       key=lambda ep: ep["goal"])  # tfds reads in the order of its keys' hashes
    sequential = list(expert_episodes("button-press-topdown-v3", 3, seed=0, size=128))
    assert len(collected) == len(sequential) == 3
    for got, want in zip(collected, sequential):
        assert got["goal"] == want["episode_metadata"]["goal_index"]
        steps = want["steps"]
        assert len(got["steps"]) == len(steps["action"])
        np.testing.assert_array_equal(np.stack([s["action"] for s in got["steps"]]), steps["action"])
        np.testing.assert_array_equal(np.stack([s["observation"]["image"] for s in got["steps"]]),
                                      steps["observation"]["image"])
        np.testing.assert_array_equal(np.stack([s["observation"]["wrist_image"] for s in got["steps"]]),
                                      steps["observation"]["wrist_image"])


class _FakePool:
    """Workers that finish their jobs' goals in a random order; goal g of a task succeeds unless g is in
    ``failing[task]``. Records every goal rolled out."""

    def __init__(self, failing: dict[str, set[int]], rng: np.random.Generator) -> None:
        self.failing, self.rng = failing, rng
        self.active: list[list[tuple]] = []
        self.rolled: dict[str, list[int]] = {}

    def submit(self, job: tuple) -> None:
        task, _, goals, quota = job
        messages, kept = [], 0
        for goal in goals:
            if kept == quota:
                break
            self.rolled.setdefault(task, []).append(goal)
            ok = goal not in self.failing.get(task, set())
            kept += ok
            messages.append((task, goal, f"{task}#{goal}" if ok else None))
        self.active.append(messages + [(task, None, quota - kept)])

    def receive(self) -> tuple:
        i = int(self.rng.integers(len(self.active)))
        message = self.active[i].pop(0)
        if not self.active[i]:
            self.active.pop(i)
        return message


def _sequential(needed: dict[str, int], failing: dict[str, set[int]]) -> tuple[list, dict[str, list[int]]]:
    """What one process going through each task's goals in order keeps, and which goals it rolls out."""
    from prismatic.eval.metaworld.experts import demonstration_goals

    kept, rolled = [], {}
    for task, n in needed.items():
        got = 0
        for goal in range(demonstration_goals(n)):
            if got == n:
                break
            rolled.setdefault(task, []).append(goal)
            if goal not in failing.get(task, set()):
                got += 1
                kept.append((task, f"{task}#{goal}"))
    return kept, rolled


@pytest.mark.parametrize("whole_task", [False, True])
def test_the_scheduler_keeps_the_sequential_goals_whatever_order_the_workers_finish_in(whole_task: bool) -> None:
    from prismatic.eval.metaworld.collect import _ordered_episodes, _TaskPlan
    from prismatic.eval.metaworld.experts import demonstration_goals

    needed = {"a": 6, "b": 3, "c": 4}
    failing = {"a": {1, 2, 7}, "b": set(), "c": {0, 5}}
    want, want_rolled = _sequential(needed, failing)
    for order_seed in range(40):
        pool = _FakePool(failing, np.random.default_rng(order_seed))
        plans = [_TaskPlan(t, n, demonstration_goals(n)) for t, n in needed.items()]
        got = list(_ordered_episodes(plans, whole_task, capacity=4, submit=pool.submit, receive=pool.receive))
        assert got == want
        assert {t: sorted(g) for t, g in pool.rolled.items()} == want_rolled  # no goal past the stopping point


def test_the_scheduler_says_when_a_task_has_too_few_successful_goals() -> None:
    from prismatic.eval.metaworld.collect import _ordered_episodes, _TaskPlan

    pool = _FakePool({"b": set(range(4, 8))}, np.random.default_rng(0))  # 4 of b's 8 goals fail: 4 < 5
    plans = [_TaskPlan("a", 2, 7), _TaskPlan("b", 5, 8)]
    stream = _ordered_episodes(plans, False, capacity=4, submit=pool.submit, receive=pool.receive)
    with pytest.raises(RuntimeError, match="the b expert succeeded on only 4 of 8 training goals; 5 successful"):
        list(stream)
