"""LeRobot datasets in the shared pipeline: the same episodes as RLDS and as LeRobot give the same frame stream
(pixels, actions, statistics, order); a mixture of an RLDS and a LeRobot dataset through ``RLDSDataset`` yields
both, resumes exactly, and has its statistics cached."""

from __future__ import annotations

import collections
import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from lerobot_test_helpers import as_rlds_episodes, make_episodes, register_twins

from prismatic.vla.datasets.datasets import RLDSDataset
from prismatic.vla.datasets.pipeline.dataset import make_interleaved_dataset
from prismatic.vla.datasets.oxe.registry import register_mixture

LENGTHS = [6, 5, 7, 6, 4, 8, 5, 6]
CAMERA_CONVERTED = "observation.images.image"
FAST = dict(traj_read_threads=2, traj_transform_threads=1, frame_transform_threads=2, prefetch=0)


@pytest.fixture(scope="module")
def twins(tmp_path_factory) -> Path:
    """``twin_rlds`` (RLDS) and ``twin_lerobot`` (its conversion: v3.0, lossless h264 with a keyframe every 3 frames,
    3 episodes per video file) holding the same episodes in the same order, under one data root."""
    from prismatic.vla.datasets.convert_formats import rlds_to_lerobot
    from prismatic.vla.datasets.rlds.writer import write_rlds_dataset

    root = tmp_path_factory.mktemp("twins")
    write_rlds_dataset(as_rlds_episodes(make_episodes(LENGTHS, size=32)), root, "twin_rlds")
    rlds_to_lerobot(root, "twin_rlds", root / "twin_lerobot", video_codec="h264-rgb", gop=3, episodes_per_video_file=3)
    register_twins("twin_rlds", "twin_lerobot", root / "twin_lerobot", camera=CAMERA_CONVERTED)
    return root


def _stream(name: str, root: Path, n: int, **kw) -> list[dict]:
    mix = make_interleaved_dataset(name, root, resize_resolution=32, shuffle_buffer_size=20, seed=3, image_aug=True,
                                   statistics_cache_dir=root / "stats", **FAST, **kw)
    return mix.statistics[name], list(itertools.islice(mix.dataset.as_numpy_iterator(), n))


def test_same_episodes_same_stream_as_rlds(twins: Path) -> None:
    stats_r, rlds = _stream("twin_rlds", twins, 60)
    stats_l, lero = _stream("twin_lerobot", twins, 60)
    assert json.dumps(stats_r, sort_keys=True) == json.dumps(stats_l, sort_keys=True)
    for a, b in zip(rlds, lero):
        for k in ("image_primary", "proprio", "timestep", "pad_mask"):
            np.testing.assert_array_equal(a["observation"][k], b["observation"][k])
        np.testing.assert_array_equal(a["action"], b["action"])
        assert a["language_instruction"] == b["language_instruction"]
        assert (a["dataset_name"], b["dataset_name"]) == (b"twin_rlds", b"twin_lerobot")
    # frames waiting as BMP instead of PNG: the same pixels
    from prismatic.vla.datasets.lerobot.config import register_lerobot_dataset
    from lerobot_test_helpers import identity

    register_lerobot_dataset("twin_bmp", root=str(twins / "twin_lerobot"), cameras={"primary": CAMERA_CONVERTED},
                             state=["observation.state"], state_encoding=-1, action_encoding=1, transform=identity,
                             frame_encoding="bmp", overwrite=True)
    _, bmp = _stream("twin_bmp", twins, 30)
    for a, b in zip(rlds, bmp):
        np.testing.assert_array_equal(a["observation"]["image_primary"], b["observation"]["image_primary"])
    # with chunking (history + future actions) too
    _, rlds = _stream("twin_rlds", twins, 20, window_size=2, future_action_window_size=3)
    _, lero = _stream("twin_lerobot", twins, 20, window_size=2, future_action_window_size=3)
    for a, b in zip(rlds, lero):
        np.testing.assert_array_equal(a["action"], b["action"])
        np.testing.assert_array_equal(a["observation"]["image_primary"], b["observation"]["image_primary"])


def test_statistics_are_ours_and_cached(twins: Path, monkeypatch) -> None:
    from prismatic.vla.datasets.pipeline import statistics as rlds_statistics
    from prismatic.vla.datasets.pipeline.dataset import mixture_statistics

    cache = twins / "stats_cached"
    stats, _ = mixture_statistics("twin_lerobot", twins, statistics_cache_dir=cache)
    actions = np.concatenate([e["action"] for e in make_episodes(LENGTHS, size=32)])
    np.testing.assert_allclose(stats["twin_lerobot"]["action"]["q01"], np.quantile(actions, 0.01, axis=0), rtol=1e-6)
    np.testing.assert_allclose(stats["twin_lerobot"]["action"]["q99"], np.quantile(actions, 0.99, axis=0), rtol=1e-6)
    assert stats["twin_lerobot"]["num_transitions"] == sum(LENGTHS) and stats["twin_lerobot"]["num_trajectories"] == 8
    assert stats["twin_lerobot"]["action"]["mask"] == [True] * 6 + [False]
    assert len(list(cache.glob("twin_lerobot--*.json"))) == 1

    def boom(*a, **k):
        raise AssertionError("recomputed despite the cache")

    monkeypatch.setattr(rlds_statistics, "compute_statistics", boom)
    assert mixture_statistics("twin_lerobot", twins, statistics_cache_dir=cache)[0] == stats
    # meta/stats.json seeds nothing unless asked, and only for a dataset read as stored (no transform, no filter)
    register_twins("twin_rlds", "twin_meta", twins / "twin_lerobot", camera=CAMERA_CONVERTED, use_meta_stats=True)
    with pytest.raises(ValueError, match="use_meta_stats needs a dataset read as stored"):
        mixture_statistics("twin_meta", twins, statistics_cache_dir=cache)
    from prismatic.vla.datasets.lerobot.config import register_lerobot_dataset

    register_lerobot_dataset("twin_meta", root=str(twins / "twin_lerobot"), cameras={"primary": CAMERA_CONVERTED},
                             state=["observation.state"], use_meta_stats=True, overwrite=True)
    seeded = mixture_statistics("twin_meta", twins, statistics_cache_dir=cache)[0]["twin_meta"]  # no pass: boom
    for k in ("q01", "q99", "min", "max", "mean"):
        np.testing.assert_allclose(seeded["action"][k], stats["twin_lerobot"]["action"][k], rtol=1e-5, atol=1e-6)
    assert seeded["num_transitions"] == sum(LENGTHS) and len(list(cache.glob("twin_meta--*.json"))) == 1
    info = json.loads((twins / "twin_lerobot/meta/stats.json").read_text())
    del info["action"]["q01"]
    (twins / "no_quantiles/meta").mkdir(parents=True)
    for sub in ("meta/info.json", "meta/tasks.parquet", "meta/episodes", "data", "videos"):
        src, dst = twins / "twin_lerobot" / sub, twins / "no_quantiles" / sub
        dst.symlink_to(src, target_is_directory=src.is_dir())
    (twins / "no_quantiles/meta/stats.json").write_text(json.dumps(info))
    register_lerobot_dataset("no_quantiles", root=str(twins / "no_quantiles"), cameras={"primary": CAMERA_CONVERTED},
                             use_meta_stats=True, overwrite=True)
    with pytest.raises(Exception, match=r"stats\.json: 'action' lacks \['q01'\].*drop use_meta_stats"):
        mixture_statistics("no_quantiles", twins, statistics_cache_dir=cache)


def test_a_mixture_with_rlds_through_rlds_dataset_resumes_exactly(twins: Path, tiny_data_dir: Path) -> None:
    # the LeRobot dataset under the RLDS data root of the tiny bridge_orig, found by its absolute lerobot_root
    register_mixture("bridge_and_lerobot", [("bridge_orig", 1.0), ("twin_lerobot", 2.0)], overwrite=True)
    kw = dict(resize_resolution=32, shuffle_buffer_size=30, seed=5, statistics_cache_dir=twins / "stats", **FAST)
    ds = RLDSDataset(tiny_data_dir, "bridge_and_lerobot", None, **kw)
    assert set(ds.dataset_statistics) == {"bridge_orig", "twin_lerobot"}
    assert len(ds) == sum(LENGTHS) + ds.dataset_statistics["bridge_orig"]["num_transitions"]
    straight = list(itertools.islice(iter(ds), 40))
    names = collections.Counter(s["dataset_name"] for s in straight)
    assert set(names) == {b"bridge_orig", b"twin_lerobot"}, names
    lerobot = [s for s in straight if s["dataset_name"] == b"twin_lerobot"]
    tasks = {t.encode() for t in ("pick up the red block", "open the drawer")}
    assert {s["language_instruction"] for s in lerobot} <= tasks and lerobot[0]["action"].shape == (1, 7)
    assert lerobot[0]["observation"]["image_primary"].shape == (1, 32, 32, 3)

    first = RLDSDataset(tiny_data_dir, "bridge_and_lerobot", None, **kw)
    head = list(itertools.islice(iter(first), 15))
    state = first.state_dict()
    resumed = RLDSDataset(tiny_data_dir, "bridge_and_lerobot", None, **kw)
    resumed.load_state_dict(state)
    tail = list(itertools.islice(iter(resumed), 25))
    for a, b in zip(head + tail, straight):
        assert a["dataset_name"] == b["dataset_name"]
        np.testing.assert_array_equal(a["observation"]["image_primary"], b["observation"]["image_primary"])
        np.testing.assert_array_equal(a["action"], b["action"])


def test_ranks_read_disjoint_episodes(twins: Path) -> None:
    from prismatic.vla.datasets.pipeline.dataset import make_dataset_from_rlds

    from prismatic.vla.datasets.lerobot.meta import load_meta

    lengths = [e.length for e in load_meta(twins / "twin_lerobot").episodes]  # tfds's stored order, kept
    assert sorted(lengths) == sorted(LENGTHS)
    seen = []
    for rank in range(2):
        ds, _ = make_dataset_from_rlds("twin_lerobot", twins, train=True, shuffle=False, rank=rank, world_size=2,
                                       statistics_cache_dir=twins / "stats")
        seen.append([len(t["action"]) for t in ds.as_numpy_iterator()])
    assert seen == [lengths[:4], lengths[4:]]  # 95 % of 8 episodes rounds to 8; two contiguous halves
