"""The LeRobot reader: episodes of v3.0 (shared files) and v2.1 folders come back exactly as written, lazily and
with bounded decoding, as raw trajectories in a tf.data stream with RLDS's split, rank and order rules."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from lerobot_test_helpers import CAMERA, TASKS, WRIST, make_episodes, write_v21, write_v30

from prismatic.vla.datasets.lerobot.config import lerobot_config
from prismatic.vla.datasets.lerobot.reader import (
    episode_order,
    load_source,
    raw_trajectory,
    read_episode,
    read_raw_trajectories,
    select_split,
)
from prismatic.vla.datasets.lerobot.video import DecodeStats

LENGTHS = [5, 7, 6, 8, 4, 9, 3]
GOP = 4


def _source(root: Path, **kw):
    cams = {"primary": CAMERA, "wrist": WRIST} if kw.pop("wrist", False) else {"primary": CAMERA}
    return load_source("lr", root.parent, lerobot_config(root=str(root), cameras=cams, state=["observation.state"],
                                                         **kw))


@pytest.fixture(scope="module")
def episodes():
    return make_episodes(LENGTHS, wrist=True)


@pytest.mark.parametrize("layout,codec", [("v3.0", "h264-rgb"), ("v3.0", None), ("v2.1", "h264-rgb"),
                                          ("v3.0-converted", "h264-rgb"), ("v3.0", "av1"), ("v2.1", "h264")])
def test_every_episode_comes_back_as_written(tmp_path: Path, episodes, layout: str, codec) -> None:
    root = tmp_path / "ds"
    if layout.startswith("v3.0"):
        write_v30(root, episodes, codec=codec, gop=GOP, per_data_file=3, per_video_file=2,
                  converted=layout.endswith("converted"))
    else:
        write_v21(root, episodes, codec=codec, gop=GOP)
    source = _source(root, wrist=True)
    for i, info in enumerate(source.meta.episodes):
        stats = DecodeStats()
        got = read_episode(source, info, image_format="array", decode_stats=stats)
        want = episodes[i]
        np.testing.assert_array_equal(got["action"], want["action"])
        np.testing.assert_array_equal(got["observation.state"], want["observation.state"])
        assert got["language_instruction"].tolist() == [want["task"].encode()] * LENGTHS[i]
        assert got["frame_index"].tolist() == list(range(LENGTHS[i]))
        assert got["index"].tolist() == list(range(sum(LENGTHS[:i]), sum(LENGTHS[: i + 1])))
        for cam in (CAMERA, WRIST):
            diff = np.abs(got[cam].astype(int) - want[cam].astype(int))
            if codec in ("h264-rgb", None):
                assert diff.max() == 0, (layout, codec, i, cam)
            else:
                assert diff.mean() < 3.0, (layout, codec, i, cam, diff.mean())
        # bounded decoding: per camera, the episode's frames plus those since the keyframe before its start
        if codec is not None:
            assert stats.returned == 2 * LENGTHS[i] and stats.decoded <= 2 * (LENGTHS[i] + GOP), (i, stats)


def test_png_stream_and_no_decoding_for_statistics(tmp_path: Path, episodes) -> None:
    from PIL import Image
    import io

    source = _source(write_v30(tmp_path / "ds", episodes, gop=GOP))
    info = source.meta.episodes[4]  # mid data file, mid video file
    pngs = read_episode(source, info)[CAMERA]
    assert pngs.dtype == object and pngs[0][:8] == b"\x89PNG\r\n\x1a\n"
    np.testing.assert_array_equal(np.stack([np.asarray(Image.open(io.BytesIO(b))) for b in pngs]), episodes[4][CAMERA])
    stats = DecodeStats()
    none = read_episode(source, info, image_format="none", decode_stats=stats)
    assert none[CAMERA].tolist() == [b""] * LENGTHS[4] and stats.decoded == 0
    assert WRIST not in none  # cameras the config does not name are not read


def test_raw_trajectories_in_tf_data(tmp_path: Path, episodes) -> None:
    source = _source(write_v30(tmp_path / "ds", episodes, gop=GOP, per_data_file=3, per_video_file=2))
    split = list(range(len(LENGTHS)))
    ds = read_raw_trajectories(source, split, shuffle=False, seed=0, num_parallel_reads=3)
    trajs = list(ds.as_numpy_iterator())
    assert [len(t["action"]) for t in trajs] == LENGTHS
    for i, t in enumerate(trajs):
        ref = raw_trajectory(source, read_episode(source, source.meta.episodes[i]), source.meta.episodes[i])
        assert set(t) == set(ref) and set(t["observation"]) == {CAMERA, "observation.state"}
        np.testing.assert_array_equal(t["action"], episodes[i]["action"])
        assert t["observation"][CAMERA].tolist() == ref["observation"][CAMERA].tolist()
        assert t["language_instruction"][0] == TASKS[i % 2].encode()
        assert t["is_first"].tolist() == [True] + [False] * (LENGTHS[i] - 1) and t["is_last"][-1]
        assert t["episode_metadata"]["episode_index"] == i
    assert source.meta.episodes[0].data_file.encode() == trajs[0]["episode_metadata"]["data_file"]


def test_action_keys_concatenate(tmp_path: Path, episodes) -> None:
    root = write_v30(tmp_path / "ds", episodes[:2], gop=GOP)
    source = _source(root, action=["observation.state", "action"])
    t = next(read_raw_trajectories(source, [0, 1], shuffle=False, seed=0).as_numpy_iterator())
    np.testing.assert_array_equal(t["action"], np.concatenate([episodes[0]["observation.state"],
                                                               episodes[0]["action"]], 1))


def test_splits_ranks_and_order(tmp_path: Path) -> None:
    root = write_v30(tmp_path / "ds", make_episodes([3] * 40, size=64), codec=None, per_data_file=4)
    source = _source(root)
    train, val = select_split(source, True), select_split(source, False)
    assert train == list(range(38)) and val == [38, 39]  # round(0.95 * 40) = 38, as tfds's train[:95%]
    parts = [select_split(source, True, r, 3) for r in range(3)]
    assert [len(p) for p in parts] == [13, 13, 12] and sum(parts, []) == train  # tfds.even_splits
    with pytest.raises(ValueError, match="rank must lie"):
        select_split(source, True, 3, 3)
    # files shuffled by the seed, each file's episodes in order; a fixed seed gives a fixed order
    a, b = episode_order(source, train, True, 1), episode_order(source, train, True, 2)
    assert sorted(a) == train and a == episode_order(source, train, True, 1) and a != b
    assert episode_order(source, train, False, 1) == train
    files = [source.meta.episodes[p].data_file for p in a]
    first_of = {f: a[files.index(f)] for f in files}
    assert all(first_of[f] % 4 == 0 for f in files)  # a file is entered at its first episode
    small = _source(write_v30(tmp_path / "one", make_episodes([3] * 5), codec=None, per_data_file=10))
    assert episode_order(small, [0, 1, 2, 3], True, 5) == [0, 1, 2, 3]  # one data file: episode order
    with pytest.raises(ValueError, match="holds no episodes"):
        select_split(_source(write_v30(tmp_path / "tiny", make_episodes([3, 3]), codec=None)), False)


def test_a_missing_frame_fails_the_stream_naming_the_video(tmp_path: Path, episodes) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = write_v30(tmp_path / "ds", episodes[:3], gop=GOP, per_video_file=3)
    path = root / "meta/episodes/chunk-000/file-000.parquet"
    table = pq.read_table(path)
    col = f"videos/{CAMERA}/from_timestamp"
    shifted = pa.array([t + (0.05 if i == 1 else 0.0) for i, t in enumerate(table.column(col).to_pylist())])
    pq.write_table(table.set_column(table.column_names.index(col), col, shifted), path)  # between two frames
    source = _source(root)
    with pytest.raises(Exception, match=r"file-000\.mp4: no video frame within the tolerance of t = 0\.550000 s"):
        list(read_raw_trajectories(source, [0, 1, 2], shuffle=False, seed=0).as_numpy_iterator())


def test_the_source_declares_its_cameras_frame_sizes(tmp_path: Path) -> None:
    """``frame_sizes``: info.json's shapes by their axis names (what the policy settings record as ``recorded``)."""
    write_v30(tmp_path / "ds", make_episodes([4, 5], size=48, wrist=True), codec="h264-rgb", gop=GOP)
    assert _source(tmp_path / "ds", wrist=True).frame_sizes() == {CAMERA: (48, 48), WRIST: (48, 48)}
