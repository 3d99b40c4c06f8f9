"""LeRobot metadata: v3.0 / v2.1 layouts (native and converted flavours), hub ids offline, and clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from lerobot_test_helpers import CAMERA, TASKS, make_episodes, write_v21, write_v30

from prismatic.vla.datasets.lerobot.config import lerobot_config
from prismatic.vla.datasets.lerobot.meta import LeRobotFormatError, load_meta, resolve_repo_id
from prismatic.vla.datasets.lerobot.reader import load_source

LENGTHS = [5, 7, 6, 8, 4]


@pytest.fixture(scope="module")
def v30(tmp_path_factory) -> Path:
    return write_v30(tmp_path_factory.mktemp("v30"), make_episodes(LENGTHS), per_data_file=3, per_video_file=2)


def test_v30_episodes_rows_and_video_windows(v30: Path) -> None:
    meta = load_meta(v30)
    assert meta.version == "v3.0" and meta.fps == 10 and meta.video_keys == [CAMERA]
    assert meta.tasks == dict(enumerate(TASKS))  # task text from pandas' unnamed index column
    starts = [sum(LENGTHS[:i]) for i in range(len(LENGTHS))]
    assert [e.from_index for e in meta.episodes] == starts
    # data files hold 3 episodes: episode 4 is the second of file-001, starting at that file's row 8
    assert [e.data_file[-16:] for e in meta.episodes] == ["file-000.parquet"] * 3 + ["file-001.parquet"] * 2
    assert [e.row_offset for e in meta.episodes] == [0, 5, 12, 0, 8]
    # video files hold 2 episodes; from_timestamp is the running duration inside the file
    seg = [meta.episodes[i].videos[CAMERA] for i in range(5)]
    assert [s.path[-12:] for s in seg] == ["file-000.mp4"] * 2 + ["file-001.mp4"] * 2 + ["file-002.mp4"]
    assert [s.from_timestamp for s in seg] == [0.0, 0.5, 0.0, 0.6, 0.0]
    assert [s.to_timestamp for s in seg] == [0.5, 1.2, 0.6, 1.4, 0.4]
    assert [e.tasks for e in meta.episodes] == [(TASKS[i % 2],) for i in range(5)]


def test_converted_flavour_and_v21(tmp_path: Path) -> None:
    conv = load_meta(write_v30(tmp_path / "conv", make_episodes(LENGTHS), converted=True))
    assert [e.row_offset for e in conv.episodes] == [0, 5, 12, 0, 8] and conv.features["action"]["fps"] == 10
    v21 = load_meta(write_v21(tmp_path / "v21", make_episodes(LENGTHS)))
    assert v21.version == "v2.1" and [e.length for e in v21.episodes] == LENGTHS
    assert v21.episodes[3].data_file == "data/chunk-000/episode_000003.parquet"
    assert v21.episodes[3].videos[CAMERA].path == f"videos/chunk-000/{CAMERA}/episode_000003.mp4"
    assert v21.episodes[3].videos[CAMERA].from_timestamp == 0.0 and v21.episodes[3].from_index == 18


def test_malformed_folders_say_which_file_and_the_fix(v30: Path, tmp_path: Path) -> None:
    with pytest.raises(LeRobotFormatError, match=r"meta/info\.json is missing.*lerobot_root"):
        load_meta(tmp_path)
    with pytest.raises(LeRobotFormatError, match="does not exist"):
        load_meta(tmp_path / "nowhere")
    old = write_v30(tmp_path / "old", make_episodes([3, 3]), version="v1.6")
    with pytest.raises(LeRobotFormatError, match=r"codebase_version 'v1\.6' is not supported.*v2\.1, v3\.0.*Convert"):
        load_meta(old)
    cfg = lerobot_config(root=str(v30), cameras={"primary": "observation.images.front"}, state=["observation.state"])
    with pytest.raises(LeRobotFormatError, match=r"image_obs_keys\['primary'\] names feature "
                                                 r"'observation\.images\.front'.*info\.json.*observation\.images\.top"):
        load_source("bad", tmp_path, cfg)
    cfg = lerobot_config(root=str(v30), cameras={"primary": CAMERA}, action=["actions"])
    with pytest.raises(LeRobotFormatError, match=r"action_keys names feature 'actions'"):
        load_source("bad", tmp_path, cfg)
    cfg = lerobot_config(root=str(v30), cameras={"primary": "observation.state"})
    with pytest.raises(LeRobotFormatError, match="not a camera"):
        load_source("bad", tmp_path, cfg)
    with pytest.raises(ValueError, match="frame_encoding must be one of"):
        load_source("bad", tmp_path, lerobot_config(root=str(v30), cameras={"primary": CAMERA}, frame_encoding="jpg"))
    # a key the transform adds is not checked
    cfg = lerobot_config(root=str(v30), cameras={"primary": CAMERA}, state=["eef"], derived_keys=["eef"])
    assert load_source("ok", tmp_path, cfg).cameras == [CAMERA]
    broken = write_v30(tmp_path / "broken", make_episodes([3, 3]))
    (broken / "data/chunk-000/file-000.parquet").unlink()
    with pytest.raises(LeRobotFormatError, match=r"data file.*missing.*file-000\.parquet"):
        load_meta(broken)
    info = json.loads((broken / "meta/info.json").read_text())
    del info["fps"]
    (broken / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(LeRobotFormatError, match=r"lacks \['fps'\]"):
        load_meta(broken)


def test_hub_ids_resolve_offline_from_the_caches(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "lerobot_home"))
    with pytest.raises(LeRobotFormatError, match=r"'me/data' is not on this machine.*hf download me/data"):
        resolve_repo_id("me/data", cache_dir=tmp_path / "hub")
    # the huggingface_hub cache layout: datasets--me--data/{refs/main, snapshots/<commit>/...}
    commit = "0" * 40
    repo = tmp_path / "hub" / "datasets--me--data"
    write_v30(repo / "snapshots" / commit, make_episodes([3, 4]))
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text(commit)
    assert resolve_repo_id("me/data", cache_dir=tmp_path / "hub") == repo / "snapshots" / commit
    # lerobot's own home wins
    home = write_v30(tmp_path / "lerobot_home" / "me" / "data", make_episodes([2]))
    assert resolve_repo_id("me/data", cache_dir=tmp_path / "hub") == home
    cfg = lerobot_config(repo_id="me/data", cameras={"primary": CAMERA})
    assert load_source("hub", tmp_path, cfg).root == home
