"""Session fixtures for the data-pipeline tests: tiny real RLDS datasets, written once per session.

* ``tiny_data_dir``: ``bridge_orig`` and ``fractal20220817_data`` in their raw layouts
  (:mod:`prismatic.vla.datasets.rlds.tiny_datasets`, 8 episodes x 10 steps, 64 px), read through the real registry.
* ``mix_data_dir``: two identical-size datasets ``tiny_mix_a`` / ``tiny_mix_b`` in a minimal layout (32 px frame,
  proprio = (episode id, step), 3-D actions), registered here with an identity transform, for mixture / rank /
  determinism tests that need to know exactly which episode a sample came from.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
from rlds_test_helpers import MIX_EPISODES, mix_episode, register_mix

from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets


@pytest.fixture(scope="session", autouse=True)
def _statistics_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Keep the statistics cache of the whole session out of ~/.cache."""
    path = tmp_path_factory.mktemp("stats_cache")
    old = os.environ.get("PRISMATIC_STATS_CACHE")
    os.environ["PRISMATIC_STATS_CACHE"] = str(path)
    yield path
    if old is None:
        os.environ.pop("PRISMATIC_STATS_CACHE", None)
    else:
        os.environ["PRISMATIC_STATS_CACHE"] = old


@pytest.fixture(scope="session")
def tiny_data_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("tiny_rlds")
    write_tiny_datasets(out, episodes=8, steps=10, size=64, seed=0)
    import prismatic.vla.datasets.oxe  # noqa: F401  (the real registry: bridge_orig, fractal20220817_data)

    return out


@pytest.fixture(scope="session")
def mix_data_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from prismatic.vla.datasets.rlds.writer import write_rlds_dataset

    out = tmp_path_factory.mktemp("mix_rlds")
    for name in ("tiny_mix_a", "tiny_mix_b"):
        write_rlds_dataset([mix_episode(name, e) for e in range(MIX_EPISODES)], out, name)
        register_mix(name)
    return out


@pytest.fixture(scope="session")
def tiny_tokenizer() -> Any:
    from prismatic.models.backbones.llm.llama2 import TINY_TOKENIZER_DIR, load_tokenizer

    return load_tokenizer(TINY_TOKENIZER_DIR)


@pytest.fixture(scope="session")
def simple_image_transform() -> Callable[[Any], Any]:
    """PIL -> float tensor [3, H, W] in [0, 1]."""
    import torch

    def transform(image: Any) -> Any:
        return torch.from_numpy(np.asarray(image, dtype=np.float32) / 255.0).permute(2, 0, 1).contiguous()

    return transform
