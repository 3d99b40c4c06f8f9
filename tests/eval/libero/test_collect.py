"""The LIBERO-Object collection: the stored frames are the harness's frames (rotation, JPEG, resize), the no-op
filter is the release's and the pipeline's, the layout is the release's LIBERO RLDS layout read by its transform;
under ``-m slow``, real expert demonstrations collected by two workers in the simulator."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from prismatic.eval.libero.collect import (build_episode, drop_noops, noop_mask, placement_seeds, record_step)
from prismatic.eval.libero.dataset import DATASET_NAME, write_dataset
from prismatic.eval.libero.preprocess import PRIMARY_CAMERA, WRIST_CAMERA, prepare_frame, robot_state

SIZE = 128
INSTRUCTION = "pick up the ketchup and place it in the basket"


def fake_observation(rng: np.random.Generator, t: int) -> dict[str, np.ndarray]:
    """A LIBERO observation with frames that differ between steps and are not symmetric under a 180-degree turn:
    a smooth gradient (JPEG keeps it) with a bright block in the top-left corner and a step-dependent band."""
    yy, xx = np.mgrid[0:SIZE, 0:SIZE]
    frames = []
    for shift in (0, 40):
        img = np.stack([(xx * 2 + t * 3) % 256, (yy * 2 + shift) % 256, (xx + yy + 5 * t) % 256], -1)
        img[:20, :30] = 255
        frames.append(img.astype(np.uint8))
    return {PRIMARY_CAMERA: frames[0], WRIST_CAMERA: frames[1],
            "robot0_eef_pos": rng.normal(0, 0.1, 3), "robot0_eef_quat": np.array([1.0, 0.0, 0.0, 0.0]),
            "robot0_gripper_qpos": np.array([0.04, -0.04]), "robot0_joint_pos": rng.normal(0, 1, 7)}


def fake_episode(rng: np.random.Generator, n: int = 12) -> tuple[list[dict], list[dict], np.ndarray]:
    obs = [fake_observation(rng, t) for t in range(n)]
    actions = rng.uniform(-1, 1, (n, 7)).astype(np.float32)
    actions[:, 6] = np.where(np.arange(n) < n // 2, -1.0, 1.0)
    actions[3, :6] = 0.0  # a no-op (still, gripper as before)
    actions[n // 2, :6] = 0.0  # still, but the gripper changes: kept
    return obs, [record_step(o) for o in obs], actions


def test_the_noop_rule_is_the_pipelines_and_drops_only_still_steps_with_an_unchanged_gripper(rng) -> None:
    from prismatic.vla.datasets.pipeline import traj_transforms
    from prismatic.vla.datasets.pipeline.tf_setup import tf

    _, steps, actions = fake_episode(rng)
    actions[0, :6] = 0.0  # the first step: still is enough
    mask = noop_mask(actions)
    assert mask.tolist() == [i in (0, 3) for i in range(len(actions))]
    np.testing.assert_array_equal(mask, traj_transforms.noop_mask(tf.constant(actions)).numpy())
    obs, kept, dropped = drop_noops(steps, list(actions))
    assert dropped == 2 and len(kept) == len(obs["image"]) == len(actions) - 2
    np.testing.assert_array_equal(kept, actions[~mask])


def test_placements_are_distinct_across_demonstrations_tries_and_seeds() -> None:
    seeds = [s for seed in (0, 1) for demo in range(50) for s in placement_seeds(seed, demo)]
    assert len(set(seeds)) == len(seeds)


def test_the_trainer_sees_the_frames_the_harness_feeds_the_policy(rng, tmp_path: Path) -> None:
    """Write a demonstration, read it through the training pipeline at the tiny VLA's 112 px: every training frame
    is, to the bit, :func:`prepare_frame` of the raw simulator frame it was recorded from (both cameras), which
    the unrotated frame is not; the state is the harness's 8-D state; actions keep LIBERO's gripper mapped to
    OpenVLA's (1 = open)."""
    from prismatic.vla.datasets.datasets import RLDSDataset

    raw, steps, actions = fake_episode(rng)
    obs, kept, dropped = drop_noops(steps, list(actions))
    write_dataset([build_episode(obs, kept, INSTRUCTION, 4, 7, dropped)], tmp_path, size=SIZE, progress=False)
    keep = ~noop_mask(actions)
    raw = [o for o, k in zip(raw, keep) if k]
    want = [prepare_frame(o[PRIMARY_CAMERA], (112, 112), False) for o in raw]
    want_wrist = [prepare_frame(o[WRIST_CAMERA], (112, 112), False) for o in raw]
    unrotated = [prepare_frame(o[PRIMARY_CAMERA][::-1, ::-1], (112, 112), False) for o in raw]
    dataset = RLDSDataset(tmp_path, DATASET_NAME, None, resize_resolution=(112, 112), shuffle_buffer_size=1,
                          camera_views=("primary", "wrist"), statistics_cache_dir=tmp_path / "stats",
                          traj_read_threads=1, traj_transform_threads=1, frame_transform_threads=1)
    seen = set()
    for i, sample in zip(range(8 * len(raw)), iter(dataset)):  # the endless stream repeats the one episode
        frame = np.asarray(sample["observation"]["image_primary"])[0]
        wrist = np.asarray(sample["observation"]["image_wrist"])[0]
        matches = [j for j, w in enumerate(want) if np.array_equal(frame, w)]
        assert len(matches) == 1, f"sample {i}: the training frame equals none of the harness's frames"
        j = matches[0]
        np.testing.assert_array_equal(wrist, want_wrist[j])
        assert not np.array_equal(frame, unrotated[j])
        assert sample["language_instruction"] == INSTRUCTION.encode()
        action = np.asarray(sample["action"]).reshape(-1, 7)[0]
        assert action[6] == (1.0 if kept[j, 6] < 0 else 0.0)  # LIBERO -1 = open -> OpenVLA 1 = open
        seen.add(j)
        if len(seen) == len(raw):
            break
    assert seen == set(range(len(raw)))
    np.testing.assert_allclose(obs["state"], np.stack([robot_state(o) for o in raw]), atol=1e-6)


@pytest.mark.slow
def test_two_workers_collect_real_expert_demonstrations(tmp_path: Path) -> None:
    """Two demonstrations of two tasks in the simulator: successful, no no-op steps, one frame per camera; the
    first demonstration is the same when one worker collects it."""
    import tensorflow_datasets as tfds

    from prismatic.eval.libero.collect import collect

    stats = collect(tmp_path / "two", 2, tasks=[0, 6], workers=2)
    assert [s["episodes"] for s in stats["tasks"].values()] == [2, 2]
    builder = tfds.builder_from_directory(stats["path"])
    episodes = list(builder.as_dataset(split="train"))
    assert len(episodes) == 4
    for episode in episodes:
        steps = list(episode["steps"])
        actions = np.stack([s["action"].numpy() for s in steps])
        assert 60 < len(steps) <= 280 and not noop_mask(actions).any()
        assert steps[-1]["is_terminal"].numpy() and steps[0]["is_first"].numpy()
        frame = steps[0]["observation"]["image"].numpy()
        assert frame.shape == (SIZE, SIZE, 3)
        assert np.abs(frame.astype(int) - steps[0]["observation"]["wrist_image"].numpy().astype(int)).mean() > 10
    meta = [int(e["episode_metadata"]["task_index"]) for e in episodes]
    assert sorted(meta) == [0, 0, 6, 6]
    one = collect(tmp_path / "one", 1, tasks=[6], workers=1)
    first_six = [e for e in episodes if int(e["episode_metadata"]["task_index"]) == 6][0]
    again = next(iter(tfds.builder_from_directory(one["path"]).as_dataset(split="train")))
    np.testing.assert_array_equal(np.stack([s["action"].numpy() for s in first_six["steps"]]),
                                  np.stack([s["action"].numpy() for s in again["steps"]]))
