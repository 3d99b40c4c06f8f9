"""Helpers shared by the data-pipeline tests (``tests/vla/datasets``; importable through pytest's ``pythonpath``)."""

from __future__ import annotations

import zlib
from typing import Any

import numpy as np

MIX_EPISODES, MIX_STEPS, MIX_SIZE = 12, 6, 32


def mix_episode(name: str, episode: int, steps: int = MIX_STEPS, size: int = MIX_SIZE) -> dict[str, Any]:
    """A minimal episode whose proprio (episode id, step) identifies every frame; actions vary with both."""
    rng = np.random.default_rng([zlib.crc32(name.encode()), episode])
    t = np.arange(steps, dtype=np.float32)
    frames = np.zeros((steps, size, size, 3), np.uint8)
    frames[:, :, :, 0] = (episode * 20) % 256
    frames[:, :, :, 1] = (np.arange(steps) * 40 % 256)[:, None, None]
    frames[:, : size // 2, : size // 2, 2] = 200  # a corner mark: 180° rotation is visible
    action = np.stack([np.sin(t + episode), np.cos(t * 0.5) * episode / 10.0, (t % 2)], axis=1).astype(np.float32)
    action[:, :2] += rng.normal(0, 0.01, size=(steps, 2)).astype(np.float32)
    return {
        "steps": {
            "observation": {
                "image": frames,
                "state": np.stack([np.full(steps, episode, np.float32), t], axis=1),
            },
            "action": action,
            "language_instruction": [f"{name} task {episode % 3}"] * steps,
        }
    }


def identity(traj: dict[str, Any]) -> dict[str, Any]:
    return traj


MIX_CONFIG: dict[str, Any] = {
    "image_obs_keys": {"primary": "image", "secondary": None, "wrist": None},
    "state_obs_keys": ["state"],
    "state_encoding": 1,
    "action_encoding": 5,
}


def register_mix(name: str, **extra: Any) -> None:
    from prismatic.vla.datasets.oxe.registry import register_dataset

    register_dataset(name, {**MIX_CONFIG, **extra}, identity, overwrite=True)
