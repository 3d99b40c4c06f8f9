"""The Meta-World wrapper: upright fast frames, GL backend selection, action conventions, disjoint goal splits."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from prismatic.eval import headless_gl
from prismatic.eval.metaworld import env as mw_env
from prismatic.eval.metaworld.env import MetaWorldEnv, from_env_action, to_env_action
from prismatic.eval.metaworld.experts import ExpertPolicy


def _table_is_in_lower_part(frame: np.ndarray) -> bool:
    """The wooden table top (brown: R > G > B) lies in the lower part of an upright frame, the wall above it."""
    r, g, b = (frame[..., c].astype(float) for c in range(3))
    wood_rows = np.nonzero((r > g) & (g > b + 8) & (r - b > 20))[0]
    return wood_rows.size > 0.2 * frame[..., 0].size and wood_rows.mean() > 0.55 * frame.shape[0]


def test_frames_are_upright_fast_and_right_with_several_envs() -> None:
    """128 px uint8 upright frames from the close and the (upside-down mounted) corner camera; each env draws in
    its own GL context, also after another env was closed (gymnasium's renderer alone then returns black)."""
    with MetaWorldEnv("reach-v3", split="eval", num_goals=1) as first:
        reference = first.reset(0)["image"]
    with MetaWorldEnv("reach-v3", split="eval", num_goals=1) as close, \
            MetaWorldEnv("reach-v3", split="eval", num_goals=1, camera="corner") as corner:
        obs = close.reset(0)
        frame_close, frame_corner = obs["image"], corner.reset(0)["image"]
        for frame in (frame_close, frame_corner):
            assert frame.shape == (128, 128, 3) and frame.dtype == np.uint8
            assert _table_is_in_lower_part(frame)
        assert not _table_is_in_lower_part(frame_close[::-1])
        assert np.array_equal(frame_close, reference)
        for _ in range(2):
            assert np.array_equal(close.render(), frame_close) and np.array_equal(corner.render(), frame_corner)
        assert obs["proprio"].shape == (4,) and obs["sim_state"].shape == (39,)
        assert close._sim.model.vis.quality.shadowsize == 0 and close._sim.model.vis.quality.offsamples == 0


def test_wrist_view_is_rendered_only_when_asked_and_shows_another_picture() -> None:
    """``image_wrist``: same size and dtype as ``image``, a different picture (the hand-mounted ``gripperPOV``), and
    drawing it leaves the primary frame as it was; without ``wrist=True`` there is no such key."""
    with MetaWorldEnv("drawer-open-v3", split="eval", num_goals=1) as plain:
        assert "image_wrist" not in plain.reset(0)
    with MetaWorldEnv("drawer-open-v3", split="eval", num_goals=1, wrist=True) as env:
        obs = env.reset(0)
        primary, wrist = obs["image"], obs["image_wrist"]
        assert wrist.shape == primary.shape == (128, 128, 3) and wrist.dtype == np.uint8
        assert np.abs(wrist.astype(int) - primary.astype(int)).mean() > 20 and wrist.std() > 10  # not blank
        assert np.array_equal(env.render(), primary) and np.array_equal(env.render_wrist(), wrist)
        moved = env.step(np.array([0.0, 1.0, 0.0, 0.0]))[0]["image_wrist"]
        assert not np.array_equal(moved, wrist)  # the camera moves with the hand
    assert mw_env.WRIST_CAMERA == "gripperPOV"


def test_rendering_the_wrist_view_changes_nothing_else() -> None:
    """The primary frames and states with and without the wrist view are the same (so datasets 1.0.0 and 1.1.0
    hold the same episodes besides the wrist frames)."""
    expert = ExpertPolicy()
    runs = []
    for wrist in (False, True):
        with MetaWorldEnv("window-open-v3", num_goals=1, wrist=wrist) as env:
            obs, seen = env.reset(0), []
            for _ in range(10):
                seen.append((obs["image"], obs["sim_state"]))
                obs = env.step(expert.env_action("window-open-v3", obs["sim_state"]))[0]
            runs.append(seen)
    for (image_a, state_a), (image_b, state_b) in zip(*runs):
        assert np.array_equal(image_a, image_b) and np.array_equal(state_a, state_b)


def test_expert_solves_reach() -> None:
    expert = ExpertPolicy()
    with MetaWorldEnv("reach-v3", split="eval", num_goals=1) as env:
        obs, done = env.reset(0), False
        while not done:
            obs, _, terminated, truncated, info = env.step(expert.env_action("reach-v3", obs["sim_state"]))
            done = terminated or truncated
        assert terminated and info["success"] and env.instruction == "reach the goal"


def test_train_and_eval_goals_are_disjoint() -> None:
    assert len({mw_env.mt1_seed(s, split) for s in range(3) for split in ("train", "eval")}) == 6
    with MetaWorldEnv("push-v3", split="train", num_goals=10) as train, \
            MetaWorldEnv("push-v3", split="eval", num_goals=10) as held:
        train_goals, eval_goals = train.goal_vectors(), held.goal_vectors()
    assert len(np.unique(train_goals, axis=0)) == 10 == len(np.unique(eval_goals, axis=0))
    assert np.linalg.norm(train_goals[:, None] - eval_goals[None], axis=-1).min() > 1e-3


def test_gripper_conventions_round_trip() -> None:
    env_actions = np.array([[0.5, -2.0, 0.1, 1.0], [0.0, 0.0, 0.0, -1.0], [0.0, 0.0, 0.0, 0.0]], np.float32)
    dataset = from_env_action(env_actions)
    np.testing.assert_allclose(dataset[:, 3], [0.0, 1.0, 0.5])  # +1 = close -> 0 = closed; -1 = open -> 1 = open
    np.testing.assert_allclose(to_env_action(dataset), np.clip(env_actions, -1, 1))


def test_no_gl_backend_names_the_packages(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    failed = subprocess.CompletedProcess([], 1, stdout="", stderr="ImportError: libEGL.so.1: cannot open")
    monkeypatch.setattr(headless_gl.subprocess, "run", lambda *a, **k: failed)
    with pytest.raises(RuntimeError, match="libegl1.*libosmesa6"):
        mw_env.ensure_headless_gl()
