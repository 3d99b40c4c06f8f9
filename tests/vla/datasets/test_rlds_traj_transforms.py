"""Trajectory filters / windows and frame ops (decode, resize, augmentation) on hand-made tensors."""

from __future__ import annotations

import ctypes
import gc
import sys
from pathlib import Path

import numpy as np
import pytest

from prismatic.bench.data import rss_mib
from prismatic.vla.datasets.pipeline import obs_transforms, traj_transforms
from prismatic.vla.datasets.pipeline.tf_setup import tf


def _traj(actions: np.ndarray, lang: str = "pick it") -> dict:
    T = actions.shape[0]
    return {
        "observation": {"proprio": tf.constant(np.arange(T, dtype=np.float32)[:, None]), "timestep": tf.range(T)},
        "action": tf.constant(actions, tf.float32),
        "language_instruction": tf.fill([T], lang),
        "dataset_name": tf.fill([T], "d"),
    }


def test_drop_first_transition() -> None:
    actions = np.stack([np.zeros(7), np.ones(7), 2 * np.ones(7)])
    out = traj_transforms.drop_first_transition(_traj(actions))
    np.testing.assert_array_equal(out["action"].numpy(), actions[1:])
    np.testing.assert_array_equal(out["observation"]["timestep"].numpy(), [1, 2])


def test_noop_filter_drops_motionless_steps_that_keep_the_gripper() -> None:
    actions = np.array(
        [
            [0, 0, 0, 0, 0, 0, 1],  # step 0, motionless: no-op
            [0.1, 0, 0, 0, 0, 0, 1],  # moves
            [0, 0, 0, 0, 0, 0, 1],  # motionless, gripper unchanged: no-op
            [0, 0, 0, 0, 0, 0, 0],  # motionless but closes the gripper: kept
            [0, 0, 0, 0, 0, 1e-5, 0],  # below the threshold: no-op
            [0, 0, 0, 0.2, 0, 0, 0],  # rotates
        ],
        np.float32,
    )
    out = traj_transforms.filter_noop_transitions(_traj(actions))
    np.testing.assert_array_equal(out["observation"]["proprio"].numpy()[:, 0], [1, 3, 5])
    # Any action width (Meta-World: 3 + gripper).
    mw = np.array([[0, 0, 0, -1], [0.5, 0, 0, -1], [0, 0, 0, -1]], np.float32)
    assert traj_transforms.noop_mask(tf.constant(mw)).numpy().tolist() == [True, False, True]


def test_has_language() -> None:
    assert bool(traj_transforms.has_language(_traj(np.zeros((2, 7)), "do it")))
    assert not bool(traj_transforms.has_language(_traj(np.zeros((2, 7)), "  ")))


def test_chunk_act_obs_history_future_and_masks() -> None:
    T = 4
    actions = np.arange(T, dtype=np.float32)[:, None].repeat(2, 1)
    out = traj_transforms.chunk_act_obs(_traj(actions), window_size=2, future_action_window_size=2)
    obs = out["observation"]["proprio"].numpy()[..., 0]  # [T, 2]
    np.testing.assert_array_equal(obs, [[0, 0], [0, 1], [1, 2], [2, 3]])
    np.testing.assert_array_equal(out["observation"]["pad_mask"].numpy(), [[0, 1], [1, 1], [1, 1], [1, 1]])
    act = out["action"].numpy()[..., 0]  # [T, W + F] = [4, 4]: t-1 .. t+2
    np.testing.assert_array_equal(act, [[0, 0, 1, 2], [0, 1, 2, 3], [1, 2, 3, 3], [2, 3, 3, 3]])
    np.testing.assert_array_equal(
        out["action_pad_mask"].numpy(), [[0, 1, 1, 1], [1, 1, 1, 1], [1, 1, 1, 0], [1, 1, 0, 0]]
    )
    assert out["language_instruction"].shape == (T,)
    with pytest.raises(ValueError):
        traj_transforms.chunk_act_obs(_traj(actions), window_size=0)


def test_flatten_to_frames_yields_every_frame_once() -> None:
    trajs = tf.data.Dataset.from_tensor_slices({"action": tf.reshape(tf.range(12.0), [3, 4])}).map(
        lambda t: {"action": tf.reshape(t["action"], [4, 1])}
    )
    flat = traj_transforms.flatten_to_frames(trajs, cycle_length=2)
    frames = [float(f["action"][0]) for f in flat.as_numpy_iterator()]
    assert sorted(frames) == list(range(12)) and frames != list(range(12))  # interleaved across trajectories


def _rss_mib() -> float:
    ctypes.CDLL(None).malloc_trim(0)  # hand freed heap pages back, so that RSS counts what is still referenced
    return rss_mib()


@pytest.mark.skipif(sys.platform != "linux" or not Path("/proc/self/status").exists()
                    or not hasattr(ctypes.CDLL(None), "malloc_trim"), reason="reads Linux's RSS after glibc's trim")
def test_flatten_to_frames_does_not_keep_whole_trajectories_alive() -> None:
    # 32 trajectories of 40 frames, each frame a 100 kB encoded "image": 122 MiB in all. Holding one frame of each
    # (as a shuffle buffer does) must hold those 32 frames (3 MiB), not their 32 trajectories.
    n, t, size = 32, 40, 100_000

    def trajectories():
        rng = np.random.default_rng(0)
        for _ in range(n):
            yield {"image": [rng.bytes(size) for _ in range(t)], "action": rng.random((t, 7), dtype=np.float32)}

    spec = {"image": tf.TensorSpec([t], tf.string), "action": tf.TensorSpec([t, 7], tf.float32)}
    frames = traj_transforms.flatten_to_frames(tf.data.Dataset.from_generator(trajectories, output_signature=spec))
    before = _rss_mib()
    kept = [f for i, f in enumerate(frames) if i % t == 0]
    gc.collect()
    grown = _rss_mib() - before
    assert len(kept) == n and all(len(f["image"].numpy()) == size for f in kept)
    assert grown < n * t * size / 2**20 / 4, f"holding {n} frames grew RSS by {grown:.0f} MiB: frames pin trajectories"


def test_decode_resize_and_padding() -> None:
    image = np.random.default_rng(0).integers(0, 256, (40, 60, 3), dtype=np.uint8)
    encoded = tf.io.encode_png(image)
    out = obs_transforms.decode_image(encoded, (20, 30)).numpy()
    expected = tf.image.resize(image.astype(np.float32), (20, 30), method="lanczos3", antialias=True).numpy()
    np.testing.assert_allclose(out, np.clip(np.round(expected), 0, 255), atol=1)
    np.testing.assert_array_equal(obs_transforms.decode_image(encoded, (40, 60)).numpy(), image)  # same size: exact
    np.testing.assert_array_equal(obs_transforms.decode_image(tf.constant(""), (8, 8)).numpy(), np.zeros((8, 8, 3)))
    rotated = obs_transforms.decode_image(encoded, (40, 60), rotate_180=True).numpy()
    np.testing.assert_array_equal(rotated, image[::-1, ::-1])


def test_augmentation_is_seeded_and_in_range() -> None:
    image = np.random.default_rng(1).integers(0, 256, (1, 32, 32, 3), dtype=np.uint8)
    seed = tf.constant([3, 4], tf.int64)
    a = obs_transforms.augment_image(tf.constant(image), seed).numpy()
    b = obs_transforms.augment_image(tf.constant(image), seed).numpy()
    c = obs_transforms.augment_image(tf.constant(image), tf.constant([5, 6], tf.int64)).numpy()
    assert a.shape == image.shape and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c) and not np.array_equal(a, image)
    with pytest.raises(ValueError, match="unknown augmentations"):
        obs_transforms.augment_image(tf.constant(image), seed, {"random_blur": 1})


def test_random_resized_crop_keeps_90_percent_of_the_area() -> None:
    # A 100x100 frame with a 1 px white border: the crop (side sqrt(0.9) ~ 95 px) can keep at most two borders.
    image = np.zeros((100, 100, 3), np.float32)
    image[0, :] = image[-1, :] = image[:, 0] = image[:, -1] = 1.0
    for s in range(5):
        out = obs_transforms.random_resized_crop(tf.constant(image), tf.constant([s, 0], tf.int64)).numpy()
        assert out.shape == image.shape
        lit_edges = sum(float(e.mean()) > 0.5 for e in (out[0], out[-1], out[:, 0], out[:, -1]))
        assert lit_edges <= 2


def test_augment_order_spec() -> None:
    assert obs_transforms.AUGMENT_ORDER == (
        "random_resized_crop", "random_brightness", "random_contrast", "random_saturation", "random_hue",
    )
    kw = obs_transforms.DEFAULT_AUGMENT_KWARGS
    assert kw["random_resized_crop"] == {"scale": (0.9, 0.9), "ratio": (1.0, 1.0)}
    assert kw["random_brightness"] == 0.2 and kw["random_contrast"] == (0.8, 1.2)
    assert kw["random_saturation"] == (0.8, 1.2) and kw["random_hue"] == 0.05
