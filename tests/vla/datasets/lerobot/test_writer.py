"""The LeRobot writer: lerobot's v3.0 / v2.1 layouts, read back exactly (lossless) or within tolerance (AV1)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from lerobot_test_helpers import CAMERA, TASKS, WRIST, make_episodes

from prismatic.vla.datasets.lerobot.config import lerobot_config
from prismatic.vla.datasets.lerobot.reader import load_source, read_episode
from prismatic.vla.datasets.lerobot.video import DecodeStats
from prismatic.vla.datasets.lerobot.writer import write_lerobot_dataset

LENGTHS = [6, 9, 5, 7, 8]


def _read_all(root: Path, wrist: bool = True) -> list[dict]:
    cams = {"primary": CAMERA, "wrist": WRIST} if wrist else {"primary": CAMERA}
    source = load_source("w", root, lerobot_config(root=str(root), cameras=cams))
    return source, [read_episode(source, e, image_format="array") for e in source.meta.episodes]


@pytest.mark.parametrize("codec", ["h264-rgb", None, "av1", "h264"])
def test_v30_layout_and_round_trip(tmp_path: Path, codec) -> None:
    episodes = make_episodes(LENGTHS, wrist=True)
    root = write_lerobot_dataset(episodes, tmp_path / "ds", fps=15, video_codec=codec, gop=3, episodes_per_file=2,
                                 episodes_per_video_file=3, crf=10)
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 15 and info["total_frames"] == sum(LENGTHS)
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["splits"] == {"train": "0:5"} and info["total_tasks"] == 2
    assert {"timestamp", "frame_index", "episode_index", "index", "task_index"} <= set(info["features"])
    assert info["features"]["action"] == {"dtype": "float32", "shape": [7], "names": None}
    assert info["features"][CAMERA]["dtype"] == ("video" if codec else "image")
    assert sorted(p.name for p in (root / "data/chunk-000").iterdir()) == [f"file-00{i}.parquet" for i in range(3)]
    if codec:
        assert len(list((root / f"videos/{CAMERA}/chunk-000").iterdir())) == 2
        assert info["features"][CAMERA]["info"]["video.codec"] == ("av1" if codec == "av1" else "h264")
    eps = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["dataset_from_index"] for e in eps] == [0, 6, 15, 20, 27] and eps[1]["tasks"] == [TASKS[1]]
    if codec:
        assert [e[f"videos/{CAMERA}/from_timestamp"] for e in eps] == [0.0, 6 / 15, 15 / 15, 0.0, 7 / 15]
    assert eps[0]["stats/action/q99"] == pytest.approx(np.quantile(episodes[0]["action"], 0.99, axis=0).tolist())
    stats = json.loads((root / "meta/stats.json").read_text())
    actions = np.concatenate([e["action"] for e in episodes])
    assert stats["action"]["q01"] == pytest.approx(np.quantile(actions, 0.01, axis=0).tolist())
    assert np.asarray(stats[CAMERA]["mean"]).shape == (3, 1, 1)
    tasks = pq.read_table(root / "meta/tasks.parquet").to_pydict()
    assert tasks == {"task_index": [0, 1], "task": list(TASKS)}

    source, back = _read_all(root)
    for ep, got in zip(episodes, back):
        np.testing.assert_array_equal(got["action"], ep["action"])
        np.testing.assert_array_equal(got["observation.state"], ep["observation.state"])
        assert set(got["language_instruction"].tolist()) == {ep["task"].encode()}
        for cam in (CAMERA, WRIST):
            diff = np.abs(got[cam].astype(int) - ep[cam].astype(int))
            assert diff.max() == 0 if codec in ("h264-rgb", None) else diff.mean() < 3.0, (codec, diff.mean())
    if codec:  # episodes start between keyframes of a shared file: at most the episode plus one GOP is decoded
        for e in source.meta.episodes:
            stats = DecodeStats()
            read_episode(source, e, decode_stats=stats)
            assert stats.decoded <= 2 * (e.length + 3), (e, stats)


def test_v21_layout_and_round_trip(tmp_path: Path) -> None:
    episodes = make_episodes(LENGTHS[:3], wrist=True)
    root = write_lerobot_dataset(episodes, tmp_path / "ds", fps=10, version="v2.1", video_codec="h264-rgb")
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v2.1" and info["total_videos"] == 6 and info["total_chunks"] == 1
    assert (root / f"videos/chunk-000/{CAMERA}/episode_000002.mp4").is_file()
    assert (root / "data/chunk-000/episode_000001.parquet").is_file()
    lines = [json.loads(x) for x in (root / "meta/episodes.jsonl").read_text().splitlines()]
    assert lines[1] == {"episode_index": 1, "tasks": [TASKS[1]], "length": LENGTHS[1]}
    assert "q01" not in json.loads((root / "meta/stats.json").read_text())["action"]  # v2.1 had no quantiles
    assert len((root / "meta/episodes_stats.jsonl").read_text().splitlines()) == 3
    _, back = _read_all(root)
    for ep, got in zip(episodes, back):
        np.testing.assert_array_equal(got[CAMERA], ep[CAMERA])
        np.testing.assert_array_equal(got["action"], ep["action"])


def test_writer_refuses_bad_input(tmp_path: Path) -> None:
    episodes = make_episodes([3, 3])
    write_lerobot_dataset(episodes, tmp_path / "ds", fps=10, video_codec=None)
    with pytest.raises(FileExistsError, match="overwrite"):
        write_lerobot_dataset(episodes, tmp_path / "ds", fps=10, video_codec=None)
    with pytest.raises(ValueError, match="needs a 'task'"):
        write_lerobot_dataset([{k: v for k, v in episodes[0].items() if k != "task"}], tmp_path / "a", fps=10)
    with pytest.raises(ValueError, match="same, non-zero length"):
        write_lerobot_dataset([{**episodes[0], "action": episodes[0]["action"][:2]}], tmp_path / "b", fps=10)
    with pytest.raises(ValueError, match="the first had"):
        write_lerobot_dataset([episodes[0], {**episodes[1], "extra": np.zeros((3, 1))}], tmp_path / "c", fps=10,
                              video_codec=None)
    with pytest.raises(ValueError, match="video_codec must be one of"):
        write_lerobot_dataset(episodes, tmp_path / "d", fps=10, video_codec="vp9")
