"""prismatic.vla.datasets.rlds.convert: a folder of episodes -> an RLDS dataset the pipeline reads; clear input errors.
(Its command line, ``scripts/convert_to_rlds.py``, runs in ``tests/scripts/test_cli.py``.)"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from prismatic.vla.datasets.pipeline import schema
from prismatic.vla.datasets.rlds import convert, reader


def _write_episode(
    folder: Path, T: int = 4, A: int = 4, size: tuple = (24, 32), actions_as: str = "npy", seed: int = 0
) -> np.ndarray:
    folder.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    for t in range(T):
        Image.fromarray(rng.integers(0, 256, (*size, 3), dtype=np.uint8)).save(folder / f"{t:03d}.png")
    actions = rng.normal(size=(T, A)).astype(np.float32)
    if actions_as == "npy":
        np.save(folder / "actions.npy", actions)
    else:
        (folder / "actions.json").write_text(json.dumps(actions.tolist()))
    (folder / "instruction.txt").write_text("push the button\n")
    return actions


def test_convert_and_read_back(tmp_path: Path) -> None:
    src = tmp_path / "episodes"
    a0 = _write_episode(src / "episode_000")
    a1 = _write_episode(src / "episode_001", T=6, actions_as="json", seed=1)
    path = convert.convert(src, tmp_path / "data", "my_robot")
    assert path == tmp_path / "data" / "my_robot" / "1.0.0"
    _, layout = convert.check_episodes(src)
    assert layout == {"action": (4,), "image": (24, 32)}
    snippet = convert.registration_snippet("my_robot", "wrist_image" in layout, "state" in layout, layout["action"][0])
    assert "register_dataset(" in snippet and "'my_robot'" in snippet and '"wrist": None' in snippet

    builder = reader.load_builder("my_robot", tmp_path / "data")
    assert builder.info.splits["train"].num_examples == 2
    ds = builder.as_dataset("train")
    lengths = sorted(len(list(ep["steps"])) for ep in ds)
    assert lengths == [4, 6]
    # Read through the pipeline with the printed (identity) registration.
    from prismatic.vla.datasets.oxe.registry import ActionEncoding, StateEncoding, register_dataset

    register_dataset(
        "my_robot",
        {"image_obs_keys": {"primary": "image"}, "state_obs_keys": [], "state_encoding": StateEncoding.NONE,
         "action_encoding": ActionEncoding.EEF_POS_GRIPPER},
        lambda traj: traj,
        overwrite=True,
    )
    trajs = list(
        schema.read_standardized_trajectories(
            reader.RLDSSource(builder), "train", "my_robot", {"image_obs_keys": {"primary": "image"}}, lambda t: t, shuffle=False, seed=0
        ).as_numpy_iterator()
    )
    got = sorted((t["action"] for t in trajs), key=len)
    np.testing.assert_allclose(got[0], a0, rtol=1e-6)
    np.testing.assert_allclose(got[1], a1, rtol=1e-6)
    assert trajs[0]["language_instruction"][0] == b"push the button"


@pytest.mark.parametrize(
    "breakage, message",
    [
        ("missing_instruction", "no instruction.txt"),
        ("empty_instruction", "instruction is empty"),
        ("count_mismatch", "5 frames but 4 actions"),
        ("nan_action", "non-finite value"),
        ("no_actions", "no actions.npy or actions.json"),
        ("other_action_dim", "layout differs"),
        ("frame_size", "frames of a camera must match"),
    ],
)
def test_bad_input_gives_a_clear_error(tmp_path: Path, breakage: str, message: str) -> None:
    src = tmp_path / "episodes"
    _write_episode(src / "episode_000")
    ep = src / "episode_001"
    _write_episode(ep, seed=1)
    if breakage == "missing_instruction":
        (ep / "instruction.txt").unlink()
    elif breakage == "empty_instruction":
        (ep / "instruction.txt").write_text("  \n")
    elif breakage == "count_mismatch":
        Image.new("RGB", (32, 24)).save(ep / "004.png")
    elif breakage == "nan_action":
        a = np.load(ep / "actions.npy")
        a[2, 0] = np.nan
        np.save(ep / "actions.npy", a)
    elif breakage == "no_actions":
        (ep / "actions.npy").unlink()
    elif breakage == "other_action_dim":
        np.save(ep / "actions.npy", np.zeros((4, 7), np.float32))
    elif breakage == "frame_size":
        Image.new("RGB", (30, 20)).save(ep / "002.png")
    with pytest.raises(convert.ConversionError, match=message):
        convert.convert(src, tmp_path / "data", "broken")
    assert not (tmp_path / "data").exists()  # checked before anything is written


def test_empty_folder(tmp_path: Path) -> None:
    with pytest.raises(convert.ConversionError, match="holds no episode folders"):
        convert.convert(tmp_path, tmp_path / "data", "empty")
    with pytest.raises(convert.ConversionError, match="is not a folder"):
        convert.convert(tmp_path / "nope", tmp_path / "data", "empty")
