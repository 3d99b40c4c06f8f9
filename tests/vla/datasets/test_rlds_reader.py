"""Reading RLDS from a data_dir: builders, splits, the common schema, and the errors users hit first."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rlds_test_helpers import MIX_CONFIG, MIX_EPISODES, identity, mix_episode, register_mix

from prismatic.vla.datasets.pipeline import schema
from prismatic.vla.datasets.rlds import reader
from prismatic.vla.datasets.pipeline.tf_setup import tf


def _first(name: str, data_dir: Path, config=None, transform=None) -> dict:
    from prismatic.vla.datasets.oxe.registry import OXE_STANDARDIZATION_TRANSFORMS, get_dataset_config

    builder = reader.load_builder(name, data_dir)
    ds = schema.read_standardized_trajectories(
        reader.RLDSSource(builder),
        "train",
        name,
        config or get_dataset_config(name),
        transform or OXE_STANDARDIZATION_TRANSFORMS[name],
        shuffle=False,
        seed=0,
    )
    return next(ds.as_numpy_iterator())


def test_tensorflow_sees_no_gpu() -> None:
    assert tf.config.get_visible_devices("GPU") == []


def test_dataset_not_found_names_the_data_dir_and_its_contents(tiny_data_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(reader.DatasetNotFoundError) as err:
        reader.load_builder("bridge_orgi", tiny_data_dir)
    msg = str(err.value)
    assert str(tiny_data_dir) in msg and "bridge_orig (1.0.0)" in msg and "fractal20220817_data (0.1.0)" in msg
    with pytest.raises(reader.DatasetNotFoundError, match="does not exist"):
        reader.load_builder("bridge_orig", tmp_path / "nowhere")
    with pytest.raises(reader.DatasetNotFoundError, match="version 9.9.9"):
        reader.load_builder("bridge_orig:9.9.9", tiny_data_dir)
    assert reader.load_builder("bridge_orig:1.0.0", tiny_data_dir).info.name == "bridge_orig"


def test_splits_and_rank_shards(mix_data_dir: Path) -> None:
    builder = reader.load_builder("tiny_mix_a", mix_data_dir)
    assert reader.select_split(builder, train=True) == "train[:95%]"
    assert reader.select_split(builder, train=False) == "train[95%:]"
    shards = [reader.select_split(builder, True, rank=r, world_size=3) for r in range(3)]
    counts = [reader.num_episodes(builder, s) for s in shards]
    assert sum(counts) == reader.num_episodes(builder, "train[:95%]") and min(counts) >= 3
    with pytest.raises(ValueError, match="none for rank"):
        reader.select_split(builder, True, rank=MIX_EPISODES + 4, world_size=MIX_EPISODES + 5)
    with pytest.raises(ValueError, match="rank must lie"):
        reader.select_split(builder, True, rank=2, world_size=2)


def test_bridge_in_the_common_schema(tiny_data_dir: Path) -> None:
    traj = _first("bridge_orig", tiny_data_dir)
    obs = traj["observation"]
    T = traj["action"].shape[0]
    assert T == 8  # 10 steps - the relabeled last step - the dropped first transition
    assert traj["action"].dtype == np.float32 and traj["action"].shape == (T, 7)
    assert set(obs) == {"image_primary", "image_secondary", "image_wrist", "proprio", "timestep", "pad_mask_dict"}
    assert obs["image_primary"].dtype == object and obs["image_primary"][0][:4] == b"\x89PNG"  # still encoded
    assert all(x == b"" for x in obs["image_wrist"])  # bridge has no wrist camera: padding
    assert obs["pad_mask_dict"]["image_primary"].all() and not obs["pad_mask_dict"]["image_wrist"].any()
    assert obs["proprio"].shape == (T, 8) and (obs["proprio"][:, 6] == 0).all()  # EEF(6) + pad(1) + gripper(1)
    np.testing.assert_array_equal(obs["timestep"], np.arange(1, T + 1))
    assert traj["language_instruction"][0].decode().startswith("move the ")
    assert (traj["dataset_name"] == b"bridge_orig").all()
    assert np.abs(traj["action"][:, :6]).sum(1).min() > 0  # the all-zero first action is gone


def test_fractal_in_the_common_schema(tiny_data_dir: Path) -> None:
    traj = _first("fractal20220817_data", tiny_data_dir)
    assert traj["action"].shape == (10, 7)
    assert set(np.unique(traj["action"][:, 6])) <= {0.0, 1.0}  # absolute gripper
    assert traj["observation"]["proprio"].shape == (10, 8)
    assert traj["language_instruction"][0].decode().startswith("move the ")


def test_configured_image_key_missing_from_the_data(mix_data_dir: Path) -> None:
    bad = {**MIX_CONFIG, "image_obs_keys": {"primary": "image_0", "secondary": None, "wrist": None}}
    expected = r"image_obs_keys\['primary'\] = 'image_0' is not in the data.*\['image', 'state'\]"
    with pytest.raises(ValueError, match=expected):
        _first("tiny_mix_a", mix_data_dir, bad, identity)


def test_non_finite_action_is_reported_with_the_dataset(tmp_path: Path) -> None:
    from prismatic.vla.datasets.rlds.writer import write_rlds_dataset

    episode = mix_episode("tiny_nan", 0)
    episode["steps"]["action"][2, 1] = np.nan
    write_rlds_dataset([episode], tmp_path, "tiny_nan")
    register_mix("tiny_nan")
    with pytest.raises(tf.errors.InvalidArgumentError, match="non-finite action .* 'tiny_nan'"):
        _first("tiny_nan", tmp_path, MIX_CONFIG, identity)


def test_unknown_mixture_lists_the_known_ones(tiny_data_dir: Path) -> None:
    from prismatic.vla.datasets.pipeline.dataset import make_interleaved_dataset

    with pytest.raises(ValueError, match=r"unknown data mixture 'brige'.*Known mixtures: \[.*'bridge'"):
        make_interleaved_dataset("brige", tiny_data_dir)
