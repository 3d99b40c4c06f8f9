"""Statistics (equal to numpy's, cached under a key that tracks data + transform) and normalization."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from rlds_test_helpers import MIX_CONFIG, MIX_EPISODES, identity, mix_episode

from prismatic.vla.datasets.statistics_file import (
    default_action_mask,
    load_dataset_statistics,
    save_dataset_statistics,
    select_statistics,
)
from prismatic.vla.normalization import NormalizationType, normalize
from prismatic.vla.normalization import unnormalize_actions as unnormalize


def _numpy_stats(x: np.ndarray) -> dict[str, np.ndarray]:
    x = x.astype(np.float64)
    return {
        "mean": x.mean(0),
        "std": x.std(0),
        "max": x.max(0),
        "min": x.min(0),
        "q01": np.quantile(x, 0.01, axis=0),
        "q99": np.quantile(x, 0.99, axis=0),
    }


def test_statistics_of_a_tiny_dataset_equal_numpys(mix_data_dir: Path, tmp_path: Path) -> None:
    from prismatic.vla.datasets.pipeline import statistics
    from prismatic.vla.datasets.rlds import reader

    builder = reader.RLDSSource(reader.load_builder("tiny_mix_a", mix_data_dir))
    stats = statistics.get_dataset_statistics(builder, "tiny_mix_a", MIX_CONFIG, identity, cache_dir=tmp_path)
    episodes = [mix_episode("tiny_mix_a", e) for e in range(MIX_EPISODES)]
    actions = np.concatenate([ep["steps"]["action"] for ep in episodes])
    states = np.concatenate([ep["steps"]["observation"]["state"] for ep in episodes])
    for key, value in _numpy_stats(actions).items():
        np.testing.assert_allclose(stats["action"][key], value, rtol=1e-6, atol=1e-7, err_msg=key)
    for key, value in _numpy_stats(states).items():
        np.testing.assert_allclose(stats["proprio"][key], value, rtol=1e-6, atol=1e-7, err_msg=key)
    assert stats["num_transitions"] == actions.shape[0]
    assert stats["num_trajectories"] == MIX_EPISODES
    assert stats["action"]["mask"] == [True, True, False]  # default: all but the last (gripper) dim
    assert set(stats) == {"action", "proprio", "num_transitions", "num_trajectories"}  # SPEC §3, nothing else


def test_statistics_are_cached_and_the_key_tracks_data_and_transform(mix_data_dir: Path, tmp_path: Path) -> None:
    from prismatic.vla.datasets.pipeline import statistics
    from prismatic.vla.datasets.rlds import reader
    from prismatic.vla.datasets.rlds.writer import write_rlds_dataset

    builder = reader.RLDSSource(reader.load_builder("tiny_mix_a", mix_data_dir))
    first = statistics.get_dataset_statistics(builder, "tiny_mix_a", MIX_CONFIG, identity, cache_dir=tmp_path)
    files = list(tmp_path.glob("tiny_mix_a--*.json"))
    assert len(files) == 1 and not list(tmp_path.glob(".*tmp"))

    # A cache hit does not read the data again.
    original = statistics.compute_statistics
    statistics.compute_statistics = lambda *a, **k: pytest.fail("statistics recomputed despite the cache")
    try:
        again = statistics.get_dataset_statistics(builder, "tiny_mix_a", MIX_CONFIG, identity, cache_dir=tmp_path)
    finally:
        statistics.compute_statistics = original
    assert again == first

    key = statistics.statistics_cache_key(builder, MIX_CONFIG, identity, True)

    def scaled(traj):  # another transform
        return {**traj, "action": traj["action"] * 2.0}

    assert statistics.statistics_cache_key(builder, MIX_CONFIG, scaled, True) != key
    assert statistics.statistics_cache_key(builder, {**MIX_CONFIG, "filter_noops": True}, identity, True) != key
    scaled_stats = statistics.get_dataset_statistics(builder, "tiny_mix_a", MIX_CONFIG, scaled, cache_dir=tmp_path)
    np.testing.assert_allclose(scaled_stats["action"]["max"], 2 * np.asarray(first["action"]["max"]), rtol=1e-6)

    # Other data under the same name and version -> another key.
    other_dir = tmp_path / "other_data"
    write_rlds_dataset([mix_episode("tiny_mix_a", e) for e in range(3)], other_dir, "tiny_mix_a")
    other = reader.RLDSSource(reader.load_builder("tiny_mix_a", other_dir))
    assert statistics.statistics_cache_key(other, MIX_CONFIG, identity, True) != key


@pytest.mark.parametrize("norm_type", list(NormalizationType))
def test_normalize_then_unnormalize_is_the_identity_where_unclipped(norm_type: NormalizationType) -> None:
    rng = np.random.default_rng(0)
    data = rng.normal(size=(2000, 7)) * [1, 2, 3, 0.1, 0.2, 0.3, 1] + [0, 1, -1, 0, 0, 0, 0.5]
    stats = {k: v.tolist() for k, v in _numpy_stats(data).items()}
    stats["mask"] = [True] * 6 + [False]
    x = data[:500].astype(np.float32)
    normalized = normalize(x, stats, norm_type)
    back = unnormalize(normalized, stats, norm_type)
    unclipped = np.abs(normalized) < 1.0
    np.testing.assert_allclose(back[unclipped], x[unclipped], atol=1e-6 * max(1.0, float(np.abs(x).max())))
    np.testing.assert_array_equal(normalized[:, 6], x[:, 6])  # unmasked: passed through
    if norm_type is not NormalizationType.NORMAL:
        assert normalized[:, :6].min() >= -1.0 and normalized[:, :6].max() <= 1.0


def test_bounds_q99_formula_constant_dims_and_missing_mask() -> None:
    stats = {"q01": [0.0, -1.0, 5.0], "q99": [2.0, 1.0, 5.0], "min": [-1, -2, 5.0], "max": [3, 2, 5.0],
             "mean": [1, 0, 5.0], "std": [1, 1, 0.0]}
    x = np.array([[1.0, 0.5, 5.0], [3.0, -3.0, 5.0]], np.float32)
    out = normalize(x, stats, "bounds_q99")  # no mask: all True (SPEC §3)
    np.testing.assert_allclose(out, [[0.0, 0.5, 0.0], [1.0, -1.0, 0.0]], atol=1e-6)
    np.testing.assert_allclose(unnormalize(out, stats, "bounds_q99")[0], [1.0, 0.5, 5.0], atol=1e-6)
    # an unmasked constant dim passes through untouched
    masked = {**stats, "mask": [True, True, False]}
    np.testing.assert_allclose(normalize(x, masked, "bounds_q99")[:, 2], [5.0, 5.0])


def test_tf_normalization_matches_numpy() -> None:
    from prismatic.vla.datasets.pipeline.statistics import normalize_tf

    rng = np.random.default_rng(1)
    data = rng.normal(size=(300, 4)).astype(np.float32)
    stats = {k: v.tolist() for k, v in _numpy_stats(data).items()}
    stats["mask"] = [True, False, True, True]
    for norm_type in NormalizationType:
        ours = normalize_tf(data, stats, norm_type).numpy()
        np.testing.assert_allclose(ours, normalize(data, stats, norm_type), atol=2e-6)


def test_default_mask() -> None:
    assert default_action_mask(7) == [True] * 6 + [False]
    assert default_action_mask(4) == [True] * 3 + [False]


def test_save_merge_and_select_statistics(tmp_path: Path) -> None:
    entry = {
        "action": {k: [0.0, 1.0] for k in ("mean", "std", "max", "min", "q01", "q99")} | {"mask": [True, False]},
        "proprio": {k: [0.0] for k in ("mean", "std", "max", "min", "q01", "q99")},
        "num_transitions": 10,
        "num_trajectories": 2,
        "cache_key": "internal",
    }
    path = save_dataset_statistics({"a": entry}, tmp_path)
    save_dataset_statistics({"b": entry}, tmp_path)  # merges
    saved = load_dataset_statistics(tmp_path)
    assert path.name == "dataset_statistics.json" and sorted(saved) == ["a", "b"]
    assert set(saved["a"]) == {"action", "proprio", "num_transitions", "num_trajectories"}
    assert saved["a"]["action"]["mask"] == [True, False] and "mask" not in saved["a"]["proprio"]
    with pytest.raises(ValueError, match=r"valid keys: \['a', 'b'\]"):
        select_statistics(saved, None)
    with pytest.raises(ValueError, match="valid keys"):
        select_statistics(saved, "c")
    assert select_statistics({"a": saved["a"]})["num_transitions"] == 10
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]


def test_config_action_normalization_mask(mix_data_dir: Path, tmp_path: Path) -> None:
    from prismatic.vla.datasets.pipeline import statistics
    from prismatic.vla.datasets.rlds import reader

    builder = reader.RLDSSource(reader.load_builder("tiny_mix_a", mix_data_dir))
    config = {**MIX_CONFIG, "action_normalization_mask": [True, False, True]}
    stats = statistics.get_dataset_statistics(builder, "tiny_mix_a", config, identity, cache_dir=tmp_path)
    assert stats["action"]["mask"] == [True, False, True]
    with pytest.raises(ValueError, match="action_normalization_mask has 2 entries"):
        statistics.get_dataset_statistics(
            builder, "tiny_mix_a", {**MIX_CONFIG, "action_normalization_mask": [True, False]}, identity, cache_dir=tmp_path
        )
