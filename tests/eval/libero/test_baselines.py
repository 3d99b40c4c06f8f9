"""The LIBERO-Object reference rates: the random policy's episode (the harness's start, uniform actions, the
environment's done) on a fake environment, and the quick start's table."""

from __future__ import annotations

import numpy as np

from prismatic.eval.libero.baselines import random_episode
from prismatic.eval.libero.policy import NOOP_ACTION
from prismatic.eval.libero.quickstart import format_table, parse_args


class CountingEnv:
    """reset / set_init_state / step; reports done at policy step ``done_at`` (after the 10 settle steps)."""

    def __init__(self, done_at: int | None = None) -> None:
        self.done_at, self.actions, self.states = done_at, [], []

    def reset(self) -> dict:
        self.actions = []
        return {}

    def set_init_state(self, state) -> dict:
        self.states.append(np.asarray(state))
        return {}

    def step(self, action):
        self.actions.append(list(action))
        done = self.done_at is not None and len(self.actions) - 10 == self.done_at
        return {}, 0.0, done, {}


def test_the_random_policy_starts_as_the_harness_and_draws_actions_in_the_box() -> None:
    env = CountingEnv()
    success, steps = random_episode(env, np.arange(3.0), np.random.default_rng(0), max_steps=50)
    assert (success, steps) == (False, 50) and len(env.actions) == 60
    assert env.actions[:10] == [list(NOOP_ACTION)] * 10
    np.testing.assert_array_equal(env.states[0], np.arange(3.0))
    acts = np.array(env.actions[10:])
    assert np.abs(acts[:, :6]).max() <= 1.0 and set(acts[:, 6]) == {-1.0, 1.0} and acts[:, :6].std() > 0.4
    again = CountingEnv()
    random_episode(again, np.arange(3.0), np.random.default_rng(0), max_steps=50)
    assert again.actions == env.actions  # seeded by (task, initial state): reproducible
    assert random_episode(CountingEnv(done_at=7), np.zeros(1), np.random.default_rng(1), 50) == (True, 7)


def test_the_table_has_a_row_per_task_and_the_mean() -> None:
    def summary(wins: list[int]) -> dict:
        tasks = {str(t): {"instruction": f"pick up the item {t}", "successes": w, "episodes": 10,
                          "success_rate": w / 10} for t, w in enumerate(wins)}
        total = {"successes": sum(wins), "episodes": 10 * len(wins), "success_rate": sum(wins) / (10 * len(wins))}
        return {"tasks": tasks, "total": total}

    table = format_table({"tiny VLA": summary([9, 7]), "scripted expert": summary([10, 10]), "random": summary([0, 0])})
    lines = table.splitlines()
    assert len(lines) == 4 and "tiny VLA" in lines[0] and "random" in lines[0]
    assert "9/10   90.0 %" in lines[1] and "7/10   70.0 %" in lines[2]
    assert lines[3].startswith("mean over tasks") and "16/20   80.0 %" in lines[3] and "0/20    0.0 %" in lines[3]


def test_the_quick_flags_shrink_every_stage_and_bad_counts_are_refused(capsys) -> None:
    args = parse_args(["--quick"])
    assert (args.tasks, args.episodes_per_task, args.train_steps, args.max_steps) == ("0,1", 2, 3, 20)
    assert parse_args([]).action_noise == 0.0 and parse_args([]).split == "validation"
    import pytest

    with pytest.raises(SystemExit):
        parse_args(["--episodes-per-task", "0"])
    assert "--episodes-per-task and --workers must be >= 1" in capsys.readouterr().err
