"""The data package's layout: one format interface (formats that do not import each other: tests/test_layering.py),
a third format that is one class, one DataConfig, and the release's import paths."""

from __future__ import annotations

import ast
import dataclasses
import importlib
import io
from pathlib import Path
from typing import Any, Callable, Mapping, Optional

import numpy as np
import pytest
from PIL import Image

import prismatic.vla.datasets as datasets_pkg

PACKAGE = Path(datasets_pkg.__file__).resolve().parent


def test_each_shared_function_has_one_definition() -> None:
    """The reader and statistics twins are gone: one standardized read, one cached statistics function."""
    for name in ("read_standardized_trajectories", "get_dataset_statistics", "statistics_cache_key",
                 "standardize_trajectories", "restructure_trajectory"):
        where = [p.relative_to(PACKAGE).as_posix() for p in PACKAGE.rglob("*.py")
                 if any(isinstance(n, ast.FunctionDef) and n.name == name for n in ast.parse(p.read_text()).body)]
        assert len(where) == 1, f"{name} is defined in {where}"


def test_both_sources_implement_the_interface(tiny_data_dir: Path) -> None:
    from prismatic.vla.datasets.oxe.registry import get_dataset_config
    from prismatic.vla.datasets.pipeline.formats import EpisodeSource, open_source

    source = open_source("bridge_orig", tiny_data_dir, get_dataset_config("bridge_orig"))
    assert isinstance(source, EpisodeSource)
    assert source.num_episodes(source.all_episodes()) == 8
    from prismatic.vla.datasets.lerobot.reader import LeRobotSource

    members = {m for m in dir(EpisodeSource) if not m.startswith("_")}
    assert members <= set(dir(LeRobotSource)), members - set(dir(LeRobotSource))


def test_an_unknown_format_names_the_known_ones() -> None:
    from prismatic.vla.datasets.pipeline.formats import open_source

    with pytest.raises(ValueError, match=r"unknown dataset format 'hdf5'; known formats: \['lerobot', 'rlds'"):
        open_source("x", "/nowhere", {"format": "hdf5"})


# --------------------------------------------------------------------------------------------------------------
# A third format, written against the interface alone: episodes held in memory
# --------------------------------------------------------------------------------------------------------------


def _png(value: int) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.full((8, 8, 3), value, np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


MEMORY_EPISODES = [
    {"image": [_png(10 * e + t) for t in range(3 + e)],
     "action": np.arange((3 + e) * 2, dtype=np.float32).reshape(3 + e, 2) + 100 * e,
     "instruction": f"task {e}"}
    for e in range(6)
]


@dataclasses.dataclass(frozen=True)
class MemorySource:
    """Everything a format must provide, for episodes held in a list (what an HDF5 reader would do from files)."""

    episodes: tuple[dict[str, Any], ...]

    def select_split(self, train: bool, rank: int = 0, world_size: int = 1) -> list[int]:
        cut = len(self.episodes) - 1
        mine = list(range(cut)) if train else [cut]
        return mine[rank::world_size]

    def all_episodes(self) -> list[int]:
        return list(range(len(self.episodes)))

    def num_episodes(self, split: list[int]) -> int:
        return len(split)

    def read_raw_trajectories(self, split: list[int], *, shuffle: bool, seed: int, num_parallel_reads: int = 1,
                              decode_images: bool = True) -> Any:
        from prismatic.vla.datasets.pipeline.tf_setup import tf

        order = list(split)
        if shuffle:
            order = [order[i] for i in np.random.default_rng(seed).permutation(len(order))]

        def gen():
            for i in order:
                ep = self.episodes[i]
                yield {"observation": {"image": np.asarray(ep["image"], object)}, "action": ep["action"],
                       "language_instruction": np.asarray([ep["instruction"]] * len(ep["action"]), object)}

        signature = {"observation": {"image": tf.TensorSpec([None], tf.string)},
                     "action": tf.TensorSpec([None, 2], tf.float32),
                     "language_instruction": tf.TensorSpec([None], tf.string)}
        return tf.data.Dataset.from_generator(gen, output_signature=signature)

    def fingerprint(self) -> dict[str, Any]:
        return {"format": "memory", "lengths": [len(e["action"]) for e in self.episodes]}

    def stored_statistics(self, name: str, config: Mapping[str, Any],
                          transform: Optional[Callable[..., Any]]) -> Optional[dict[str, Any]]:
        return None

    def frame_sizes(self) -> dict[str, tuple[int, int]]:
        return {}  # frames of any size


def test_a_third_format_is_one_class_and_joins_a_mixture_with_rlds(tiny_data_dir: Path, tmp_path: Path) -> None:
    from prismatic.vla.datasets.oxe.registry import OXE_DATASET_CONFIGS, OXE_STANDARDIZATION_TRANSFORMS, register_dataset
    from prismatic.vla.datasets.pipeline.dataset import make_interleaved_dataset
    from prismatic.vla.datasets.pipeline.formats import EpisodeSource, _FORMATS, register_format

    assert isinstance(MemorySource(()), EpisodeSource)
    register_format("memory", lambda name, data_dir, config: MemorySource(tuple(MEMORY_EPISODES)))
    try:
        register_dataset("memory_demo", {"format": "memory", "image_obs_keys": {"primary": "image"},
                                         "state_obs_keys": [], "state_encoding": -1, "action_encoding": 5},
                         lambda t: t, overwrite=True)
        mix = make_interleaved_dataset([("memory_demo", 1.0), ("bridge_orig", 1.0)], tiny_data_dir,
                                       resize_resolution=8, shuffle_buffer_size=1, traj_read_threads=1,
                                       traj_transform_threads=1, frame_transform_threads=1,
                                       statistics_cache_dir=tmp_path)
        train_actions = np.concatenate([e["action"] for e in MEMORY_EPISODES])
        stats = mix.statistics["memory_demo"]
        assert stats["num_transitions"] == len(train_actions) and stats["num_trajectories"] == 6
        np.testing.assert_allclose(stats["action"]["q99"], np.quantile(train_actions, 0.99, axis=0), rtol=1e-6)
        names = set()
        for frame in mix.dataset.take(40).as_numpy_iterator():
            names.add(frame["dataset_name"].decode())
            if frame["dataset_name"] == b"memory_demo":
                assert frame["observation"]["image_primary"].shape == (1, 8, 8, 3)
                assert frame["language_instruction"].decode().startswith("task ")
        assert names == {"memory_demo", "bridge_orig"}
    finally:
        _FORMATS.pop("memory", None)
        OXE_DATASET_CONFIGS.pop("memory_demo", None)
        OXE_STANDARDIZATION_TRANSFORMS.pop("memory_demo", None)


# --------------------------------------------------------------------------------------------------------------
# One DataConfig
# --------------------------------------------------------------------------------------------------------------


def test_data_config_normalizes_what_callers_pass_and_names_unknown_settings() -> None:
    from prismatic.vla.datasets.pipeline.config import DataConfig
    from prismatic.vla.normalization import NormalizationType

    a = DataConfig.from_kwargs([["a", 1], ("b", 2.0)], resize_resolution=64, camera_views=["primary", "wrist"],
                               action_normalization_type="bounds")
    b = DataConfig((("a", 1.0), ("b", 2.0)), resize_resolution=(64, 64), camera_views=("primary", "wrist"),
                   action_normalization_type=NormalizationType.BOUNDS)
    assert a == b and a.resize_resolution == (64, 64)
    with pytest.raises(TypeError, match=r"unknown data pipeline settings \['image_size'\]; the settings are .*"
                                        r"resize_resolution"):
        DataConfig.from_kwargs("bridge_orig", image_size=64)
    with pytest.raises(ValueError, match="camera_views must be a list"):
        DataConfig("bridge_orig", camera_views="wrist")  # type: ignore[arg-type]
    state = a.stream_state()
    assert state["data_mix"] == [["a", 1.0], ["b", 2.0]] and state["action_normalization_type"] == "bounds"
    assert not {"traj_read_threads", "prefetch", "autotune", "ram_budget_gb"} & set(state)


def test_the_saved_stream_state_is_the_config_plus_rank(tiny_data_dir: Path, tmp_path: Path) -> None:
    from prismatic.vla.datasets.datasets import RLDSDataset
    from prismatic.vla.datasets.pipeline.config import DataConfig, SPEED_ONLY_FIELDS

    ds = RLDSDataset(tiny_data_dir, "bridge_orig", None, 32, 16, True, False, seed=3, traj_read_threads=1,
                     statistics_cache_dir=tmp_path, rank=0, world_size=1)
    config = ds.config
    assert config == DataConfig("bridge_orig", resize_resolution=(32, 32), shuffle_buffer_size=16, seed=3,
                                traj_read_threads=1)
    state = ds.state_dict()
    recorded = {f.name for f in dataclasses.fields(DataConfig)} - SPEED_ONLY_FIELDS
    assert recorded | {"rank", "world_size", "version", "samples_yielded", "consumed"} == set(state)
    same = RLDSDataset(tiny_data_dir, config, None, rank=0, world_size=1, statistics_cache_dir=tmp_path)
    same.load_state_dict(state)  # the same stream, built from the config object
    other = RLDSDataset(tiny_data_dir, dataclasses.replace(config, seed=4), None, rank=0, world_size=1,
                        statistics_cache_dir=tmp_path)
    with pytest.raises(ValueError, match="seed=3 vs 4"):
        other.load_state_dict(state)
    with pytest.raises(TypeError, match="not beside it"):
        RLDSDataset(tiny_data_dir, config, None, seed=5)


# --------------------------------------------------------------------------------------------------------------
# The release's import paths
# --------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("old", "new", "names"), [
    ("prismatic.vla.datasets", "prismatic.vla.datasets.datasets",
     ["RLDSDataset", "RLDSBatchTransform", "PaddedCollatorForActionPrediction"]),
    ("prismatic.vla.datasets.rlds", "prismatic.vla.datasets.pipeline.dataset",
     ["make_interleaved_dataset", "make_dataset_from_rlds"]),
    ("prismatic.vla.datasets.rlds.oxe", "prismatic.vla.datasets.oxe",
     ["OXE_NAMED_MIXTURES", "OXE_DATASET_CONFIGS", "OXE_STANDARDIZATION_TRANSFORMS", "register_dataset"]),
])
def test_release_paths_reexport_the_one_implementation(old: str, new: str, names: list[str]) -> None:
    for name in names:
        assert getattr(importlib.import_module(old), name) is getattr(importlib.import_module(new), name), name


def test_the_recorded_frame_sizes_of_a_mixture_are_per_camera_and_none_where_the_datasets_differ(
        tiny_data_dir: Path) -> None:
    """RLDS declares its frames' size in the feature spec; a camera is None where a dataset does not declare it
    (a format of frames of any size, a camera it lacks) or two datasets disagree (the tiny bridge's 64 x 64 and the
    tiny fractal's 64 x 80, as the real ones differ)."""
    from prismatic.vla.datasets.oxe.registry import OXE_DATASET_CONFIGS, register_dataset
    from prismatic.vla.datasets.pipeline.dataset import recorded_frame_sizes
    from prismatic.vla.datasets.pipeline.formats import _FORMATS, open_source, register_format

    source = open_source("bridge_orig", tiny_data_dir, OXE_DATASET_CONFIGS["bridge_orig"])
    assert source.frame_sizes() == {f"image_{k}": (64, 64) for k in range(4)}  # the tiny bridge's four cameras
    assert recorded_frame_sizes("bridge_orig", tiny_data_dir, ("primary", "wrist")) == {
        "primary": (64, 64), "wrist": None}
    assert recorded_frame_sizes("fractal20220817_data", tiny_data_dir, ("primary",)) == {"primary": (64, 80)}
    assert recorded_frame_sizes([("bridge_orig", 1.0), ("fractal20220817_data", 1.0)], tiny_data_dir,
                                ("primary",)) == {"primary": None}
    register_format("memory", lambda name, data_dir, config: MemorySource(tuple(MEMORY_EPISODES)))
    register_dataset("memory_demo", {"format": "memory", "image_obs_keys": {"primary": "image"},
                                     "state_obs_keys": [], "state_encoding": -1, "action_encoding": 5},
                     lambda t: t, overwrite=True)
    try:
        assert recorded_frame_sizes("memory_demo", tiny_data_dir, ("primary",)) == {"primary": None}
        assert recorded_frame_sizes([("memory_demo", 1.0), ("bridge_orig", 1.0)], tiny_data_dir, ("primary",)) == {
            "primary": None}
    finally:
        _FORMATS.pop("memory")
        OXE_DATASET_CONFIGS.pop("memory_demo")
