"""prismatic.vla.datasets.rlds.tiny_datasets writes real RLDS in the raw Bridge / Fractal layouts, with learnable
actions (its command line, ``scripts/make_tiny_rlds.py``: ``tests/scripts/test_cli.py``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from prismatic.vla.datasets.rlds import reader, tiny_datasets


def test_real_layouts_and_shapes(tmp_path: Path) -> None:
    written = tiny_datasets.write_tiny_datasets(tmp_path, episodes=2, steps=3)  # real image shapes
    assert set(written) == {"bridge_orig", "fractal20220817_data"}
    bridge = reader.load_builder("bridge_orig", tmp_path)
    steps = bridge.info.features["steps"]
    assert str(bridge.info.version) == "1.0.0" and bridge.info.splits["train"].num_examples == 2
    assert {f"image_{k}" for k in range(4)} | {"state"} == set(steps["observation"].keys())
    assert steps["observation"]["image_0"].shape == (256, 256, 3) and steps["action"].shape == (7,)
    assert {"language_instruction", "reward", "discount", "is_first", "is_last", "is_terminal"} <= set(steps.keys())

    fractal = reader.load_builder("fractal20220817_data", tmp_path)
    fsteps = fractal.info.features["steps"]
    assert str(fractal.info.version) == "0.1.0"
    assert fsteps["observation"]["image"].shape == (256, 320, 3)
    assert fsteps["observation"]["natural_language_embedding"].shape == (512,)
    assert set(fsteps["action"].keys()) == {
        "world_vector", "rotation_delta", "gripper_closedness_action", "terminate_episode",
        "base_displacement_vector", "base_displacement_vertical_rotation",
    }
    terminate = fsteps["action"]["terminate_episode"]
    assert terminate.shape == (3,) and terminate.dtype.name == "int32"


def test_actions_are_a_function_of_frame_and_instruction() -> None:
    episodes = list(tiny_datasets.bridge_episodes(6, 10, 64, seed=0))
    all_actions = np.concatenate([ep["steps"]["action"][1:] for ep in episodes])
    assert all_actions[:, :6].std(0).min() > 1e-3  # non-constant
    assert set(np.unique(all_actions[:, 6])) == {0.0, 1.0}
    for ep in episodes:
        steps = ep["steps"]
        assert not steps["action"][0].any()  # Bridge's all-zero first transition
        text = steps["language_instruction"][0]
        color = text.split()[2]
        corner = text.split(" to the ")[1]
        for t in range(1, 10):
            # the square's centre, read back from the frame, and the instruction give the action
            frame = steps["observation"]["image_0"][t]
            ys, xs = np.nonzero((frame == tiny_datasets.COLORS[color]).all(-1))
            position = np.array([xs.mean(), ys.mean()]) / 63.0
            expected = tiny_datasets.expert_action(position, color, corner)
            np.testing.assert_allclose(steps["action"][t][:6], expected[:6], atol=0.02)
        # the state integrates the motion: Bridge's relabeling recovers the actions
        state = steps["observation"]["state"]
        np.testing.assert_allclose(state[1:, :6] - state[:-1, :6], steps["action"][:-1, :6], atol=1e-6)

