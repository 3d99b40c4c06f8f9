"""The environments of the LIBERO tests. A real one (libero_spatial task 0, 256 x 256 cameras) is built once per
session and shared; on this 2-core machine building it takes 10-16 s, each reset (LIBERO rebuilds its MuJoCo model)
3-13 s and each step 0.15-0.9 s depending on the load, so the rollout tests run on it under ``-m slow`` only. The
default run drives the same harness code through :class:`FakeEnv`, which has LIBERO's interface and observation
keys, so that it stays well under a minute."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from prismatic.eval.libero.suites import LiberoSuite, LiberoTask, make_env


class FakeEnv:
    """LIBERO's ``reset`` / ``set_init_state`` / ``step`` / ``close`` with fixed random 256 x 256 frames and a robot
    state, never done; ``stepped`` counts the steps since the last reset."""

    def __init__(self) -> None:
        rng = np.random.default_rng(0)
        self.obs = {"agentview_image": rng.integers(0, 256, (256, 256, 3), dtype=np.uint8),
                    "robot0_eye_in_hand_image": rng.integers(0, 256, (256, 256, 3), dtype=np.uint8),
                    "robot0_eef_pos": np.array([0.1, -0.2, 1.0]), "robot0_eef_quat": np.array([1.0, 0.0, 0.0, 0.0]),
                    "robot0_gripper_qpos": np.array([0.04, -0.04])}

    def reset(self) -> dict:
        return self.obs

    def set_init_state(self, state: np.ndarray) -> dict:
        return self.obs

    def step(self, action: list[float]) -> tuple:
        if len(action) != 7:
            raise ValueError(f"LIBERO takes 7-D actions, got {len(action)}")
        return self.obs, 0.0, False, {}

    def close(self) -> None:
        pass


class SharedEnv:
    """The session's environment behind the harness's ``env_factory``: ``close`` is a no-op (the fixture closes it),
    and every action sent and every initial state set is recorded; ``done_at`` makes ``step`` report success at
    that policy step (counted after the 10 no-op steps), to check that success is the environment's ``done``."""

    def __init__(self, env: Any) -> None:
        self.env, self.actions, self.init_states, self.done_at = env, [], [], None

    def reset(self) -> Any:
        self.actions = []
        return self.env.reset()

    def set_init_state(self, state: np.ndarray) -> Any:
        self.init_states.append(np.array(state))
        return self.env.set_init_state(state)

    def step(self, action: list[float]) -> tuple:
        self.actions.append(list(action))
        obs, reward, done, info = self.env.step(action)
        if self.done_at is not None and len(self.actions) - 10 == self.done_at:
            done = True
        return obs, reward, done, info

    def close(self) -> None:
        pass


@pytest.fixture
def fake_env() -> FakeEnv:
    return FakeEnv()


@pytest.fixture(scope="session")
def spatial_task() -> LiberoTask:
    return LiberoSuite("libero_spatial").task(0)


@pytest.fixture(scope="session")
def real_env(spatial_task):
    env = make_env(spatial_task)
    yield env
    env.close()


@pytest.fixture(params=["fake", pytest.param("real", marks=pytest.mark.slow)])
def shared_env(request) -> SharedEnv:
    """The recording wrapper around a :class:`FakeEnv` (default run) or the session's real environment (slow)."""
    return SharedEnv(FakeEnv() if request.param == "fake" else request.getfixturevalue("real_env"))


@pytest.fixture(scope="session")
def settled_obs(real_env, spatial_task) -> dict[str, np.ndarray]:
    """An observation of initial state 3 after the 10 no-op steps: fixed frames and state for the pixel tests."""
    real_env.reset()
    obs = real_env.set_init_state(spatial_task.init_states[3])
    for _ in range(10):
        obs, *_ = real_env.step([0, 0, 0, 0, 0, 0, -1])
    return {k: np.array(v) for k, v in obs.items()}
