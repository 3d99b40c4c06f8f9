"""RLDS <-> LeRobot conversion: names map one to one, episodes keep their order, frames and actions are exact."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from lerobot_test_helpers import CAMERA, make_episodes, write_v21
from PIL import Image

from prismatic.vla.datasets.convert_formats import lerobot_to_rlds, registration_snippet, rlds_to_lerobot
from prismatic.vla.datasets.lerobot.meta import load_meta
from prismatic.vla.datasets.rlds.reader import load_builder, read_raw_trajectories


def _rlds(data_dir: Path, name: str, split: str = "train") -> list[dict]:
    return list(read_raw_trajectories(load_builder(name, data_dir), split, shuffle=False, seed=0).as_numpy_iterator())


def _png(b: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(b)).convert("RGB"))


def test_rlds_to_lerobot_and_back(tiny_data_dir: Path, tmp_path: Path) -> None:
    root = rlds_to_lerobot(tiny_data_dir, "bridge_orig", tmp_path / "bridge_lerobot", fps=5, video_codec="h264-rgb",
                           episodes_per_file=3, episodes_per_video_file=2)
    meta = load_meta(root)
    assert {"observation.images.image_0", "observation.images.image_3", "observation.state", "action",
            "next.reward", "next.discount", "next.done"} <= set(meta.features)
    assert meta.features["observation.images.image_0"]["dtype"] == "video"
    assert meta.info["splits"] == {"train": "0:8"}
    back = lerobot_to_rlds(root, tmp_path / "rlds", "bridge_back")
    assert back == tmp_path / "rlds" / "bridge_back" / "1.0.0"
    original, again = _rlds(tiny_data_dir, "bridge_orig"), _rlds(tmp_path / "rlds", "bridge_back")
    assert len(original) == len(again) == 8
    # LeRobot keeps the RLDS order; tfds's writer then stores the episodes in an order of its own (it shuffles
    # examples by key), so the RLDS copy is matched to the original by content
    lerobot_order = [e.length for e in meta.episodes]
    assert lerobot_order == [len(t["action"]) for t in original]
    again = sorted(again, key=lambda t: [a["action"].tobytes() for a in original].index(t["action"].tobytes()))
    for a, b in zip(original, again):
        for k in ("image_0", "image_1", "image_3"):
            np.testing.assert_array_equal(np.stack([_png(x) for x in a["observation"][k]]),
                                          np.stack([_png(x) for x in b["observation"][k]]))
        np.testing.assert_array_equal(a["observation"]["state"], b["observation"]["state"])
        np.testing.assert_array_equal(a["action"], b["action"])
        assert a["language_instruction"].tolist() == b["language_instruction"].tolist()
        np.testing.assert_array_equal(a["reward"], b["reward"])
        np.testing.assert_array_equal(a["is_terminal"], b["is_terminal"])


def test_lerobot_to_rlds_keeps_splits(tmp_path: Path) -> None:
    import json

    episodes = make_episodes([4, 6, 5, 3], size=32)
    root = write_v21(tmp_path / "v21", episodes, codec="h264-rgb")
    info = json.loads((root / "meta/info.json").read_text())
    info["splits"] = {"train": "0:3", "val": "3:4"}
    (root / "meta/info.json").write_text(json.dumps(info))
    lerobot_to_rlds(root, tmp_path / "rlds", "from_v21")
    train, val = _rlds(tmp_path / "rlds", "from_v21", "train"), _rlds(tmp_path / "rlds", "from_v21", "val")
    assert sorted(len(t["action"]) for t in train) == [4, 5, 6] and [len(t["action"]) for t in val] == [3]
    for t in train + val:
        ep = next(e for e in episodes if e["action"].tobytes() == t["action"].tobytes())
        np.testing.assert_array_equal(np.stack([_png(x) for x in t["observation"]["top"]]), ep[CAMERA])
        np.testing.assert_array_equal(t["action"], ep["action"])
        assert t["language_instruction"][0].decode() == ep["task"]
    # LeRobot again, and the splits survive the trip
    again = rlds_to_lerobot(tmp_path / "rlds", "from_v21", tmp_path / "again", video_codec=None)
    assert json.loads((again / "meta/info.json").read_text())["splits"] == {"train": "0:3", "val": "3:4"}
    assert set(load_meta(again).features) >= {"observation.images.top", "observation.state", "action"}


def test_registration_snippet_runs(tmp_path: Path) -> None:
    root = write_v21(tmp_path / "v21", make_episodes([3, 3], size=32, wrist=True), codec=None)
    code = registration_snippet("snippet_ds", root)
    assert "observation.images.top" in code and "'wrist': 'observation.images.wrist'" in code
    exec(compile(code, "<snippet>", "exec"), {})
    from prismatic.vla.datasets.oxe.registry import get_dataset_config

    assert get_dataset_config("snippet_ds")["image_obs_keys"]["primary"] == "observation.images.top"
