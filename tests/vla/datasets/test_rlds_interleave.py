"""Mixtures: weighted sampling, fixed seed -> fixed stream, disjoint ranks, val splits, per-dataset options."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from rlds_test_helpers import MIX_EPISODES, MIX_STEPS, register_mix

from prismatic.vla.datasets.pipeline.dataset import allocate_threads, make_interleaved_dataset

FAST = dict(
    resize_resolution=16, shuffle_buffer_size=64, traj_read_threads=1, traj_transform_threads=1, frame_transform_threads=2
)
MIX_AB = [("tiny_mix_a", 1.0), ("tiny_mix_b", 1.0)]


def _take(mix, n: int) -> list[dict]:
    return list(itertools.islice(mix.dataset.as_numpy_iterator(), n))


def _identity(sample: dict) -> tuple:
    """(dataset, episode id, step) of a mix sample, read off its (normalized, hence rounded) proprio."""
    return (sample["dataset_name"], *np.round(sample["observation"]["proprio"][-1], 4).tolist())


def test_same_seed_same_first_100_samples(mix_data_dir: Path) -> None:
    # The second run uses other thread counts: parallelism changes the speed, never the stream.
    other_threads = {**FAST, "traj_read_threads": 3, "traj_transform_threads": 2, "frame_transform_threads": 1}
    runs = [
        _take(make_interleaved_dataset(MIX_AB, mix_data_dir, seed=3, image_aug=True, **kw), 100)
        for kw in (FAST, other_threads)
    ]
    for a, b in zip(*runs):
        assert _identity(a) == _identity(b)
        np.testing.assert_array_equal(a["action"], b["action"])
        np.testing.assert_array_equal(a["observation"]["image_primary"], b["observation"]["image_primary"])


def test_two_ranks_see_disjoint_samples(mix_data_dir: Path) -> None:
    seen = []
    for rank in range(2):
        mix = make_interleaved_dataset(
            [("tiny_mix_a", 1), ("tiny_mix_b", 1)], mix_data_dir, seed=0, rank=rank, world_size=2, **FAST
        )
        seen.append({_identity(s) for s in _take(mix, 200)})
    assert seen[0] and seen[1] and not seen[0] & seen[1]
    # Each rank still covers its whole slice of the data (200 samples > its ~66 frames).
    assert len(seen[0]) + len(seen[1]) >= 0.9 * 2 * (MIX_EPISODES * 0.95) * MIX_STEPS


def test_weights_3_to_1_sample_3_to_1(mix_data_dir: Path) -> None:
    mix = make_interleaved_dataset([("tiny_mix_a", 3.0), ("tiny_mix_b", 1.0)], mix_data_dir, seed=11, **FAST)
    assert mix.sample_weights == pytest.approx({"tiny_mix_a": 0.75, "tiny_mix_b": 0.25})
    names = [s["dataset_name"] for s in _take(mix, 4000)]
    a = names.count(b"tiny_mix_a")
    frac = a / len(names)
    assert abs(frac - 0.75) <= 0.05 * 0.75, frac
    assert abs(a / (len(names) - a) - 3.0) <= 0.05 * 3.0, a / (len(names) - a)


def test_val_split_is_finite_and_unshuffled(mix_data_dir: Path) -> None:
    mix = make_interleaved_dataset("tiny_mix_a", mix_data_dir, train=False, **FAST)
    samples = list(mix.dataset.as_numpy_iterator())  # train[95%:] of 12 episodes: the last one
    assert len(samples) == MIX_STEPS and len({_identity(s) for s in samples}) == MIX_STEPS


def test_whole_pipeline_on_the_tiny_datasets(tiny_data_dir: Path) -> None:
    mix = make_interleaved_dataset(
        [("bridge_orig", 1.0), ("fractal20220817_data", 2.0)],
        tiny_data_dir,
        resize_resolution=224,
        camera_views=("primary", "secondary", "wrist"),
        image_aug=True,
        window_size=2,
        future_action_window_size=3,
        shuffle_buffer_size=50,
        traj_read_threads=2,
        traj_transform_threads=2,
        frame_transform_threads=2,
    )
    # sampling weight = mixture weight x num_transitions, normalized
    n_b = mix.statistics["bridge_orig"]["num_transitions"]
    n_f = mix.statistics["fractal20220817_data"]["num_transitions"]
    assert (n_b, n_f) == (64, 80)  # bridge loses two steps per episode (relabeling, first transition)
    total = n_b + 2 * n_f
    assert mix.sample_weights == pytest.approx({"bridge_orig": n_b / total, "fractal20220817_data": 2 * n_f / total})
    samples = _take(mix, 24)
    for s in samples:
        obs = s["observation"]
        assert obs["image_primary"].shape == (2, 224, 224, 3) and obs["image_primary"].dtype == np.uint8
        assert obs["image_wrist"].shape == (2, 224, 224, 3)
        assert s["action"].shape == (5, 7) and s["action_pad_mask"].shape == (5,)
        assert np.abs(s["action"][:, :6]).max() <= 1.0
        assert obs["pad_mask"].shape == (2,) and s["language_instruction"].startswith(b"move the ")
    assert {s["dataset_name"] for s in samples} == {b"bridge_orig", b"fractal20220817_data"}
    # bridge's secondary camera is real, its wrist camera padding (black even with augmentation)
    bridge = next(s for s in samples if s["dataset_name"] == b"bridge_orig")
    assert bridge["observation"]["image_secondary"].max() > 0 and bridge["observation"]["image_wrist"].max() == 0


def test_rotate_images_180_config(tmp_path: Path) -> None:
    from prismatic.vla.datasets.rlds.writer import write_rlds_dataset
    from rlds_test_helpers import mix_episode

    episode = mix_episode("tiny_rot", 0)
    write_rlds_dataset([episode], tmp_path, "tiny_rot")
    register_mix("tiny_rot", rotate_images_180=True)
    mix = make_interleaved_dataset("tiny_rot", tmp_path, **{**FAST, "resize_resolution": 32, "shuffle_buffer_size": 1})
    for s in _take(mix, 3):
        t = int(s["observation"]["timestep"][-1])
        raw = episode["steps"]["observation"]["image"][t]
        np.testing.assert_array_equal(s["observation"]["image_primary"][-1], raw[::-1, ::-1])


def test_filter_noops_config(tmp_path: Path) -> None:
    from prismatic.vla.datasets.rlds.writer import write_rlds_dataset
    from rlds_test_helpers import mix_episode

    episode = mix_episode("tiny_noop", 0)
    episode["steps"]["action"][[1, 2]] = [0.0, 0.0, episode["steps"]["action"][0, 2]]  # motionless, same gripper
    episode["steps"]["action"][2, 2] = episode["steps"]["action"][1, 2]
    write_rlds_dataset([episode], tmp_path, "tiny_noop")
    register_mix("tiny_noop", filter_noops=True)
    mix = make_interleaved_dataset("tiny_noop", tmp_path, **FAST)
    steps = {int(s["observation"]["timestep"][-1]) for s in _take(mix, 30)}
    assert steps == set(range(MIX_STEPS)) - {1, 2}


def test_allocate_threads() -> None:
    assert allocate_threads(8, [3, 1]) == [6, 2]
    assert allocate_threads(2, [1, 1, 1]) == [1, 1, 1]
    assert sum(allocate_threads(16, [0.5, 0.2, 0.2, 0.1])) == 16
