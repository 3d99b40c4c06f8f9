"""Shared fixtures: tiny models and checkpoints built from the real classes (no downloads)."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("WANDB_MODE", "disabled")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import numpy as np
import pytest
from tiny_models import make_tiny_vla


@pytest.fixture(scope="session")
def tiny_vla():
    return make_tiny_vla()


@pytest.fixture(scope="session")
def tiny_vla_dir(tmp_path_factory, tiny_vla) -> Path:
    """A tiny checkpoint directory in the released layout (sharded safetensors)."""
    from prismatic.models.checkpoint import save_checkpoint

    model, processor = tiny_vla
    return save_checkpoint(model, processor, tmp_path_factory.mktemp("ckpt") / "tiny-openvla", max_shard_size="1MB")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)
