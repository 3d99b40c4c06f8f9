"""Helpers for tests that read a trainer's sharded checkpoint: every tensor of a step directory by flat name."""

from __future__ import annotations

from pathlib import Path

import torch


def load_dcp(step: Path) -> dict[str, torch.Tensor]:
    """The full tensors of ``step/dcp`` (all ranks' shards joined) by dotted name: ``model.<param>``, ``optim...``,
    ``ema.<param>``. Converted once to ``<step>.pt`` beside the run's ``checkpoints/``."""
    from torch.distributed.checkpoint.format_utils import dcp_to_torch_save

    out = step.parent.parent / f"{step.name}.pt"
    if not out.exists():
        dcp_to_torch_save(step / "dcp", out)
    return flatten(torch.load(out, weights_only=True))


def flatten(tree: dict) -> dict[str, torch.Tensor]:
    """The tensors of a nested dict by dotted name."""
    flat: dict[str, torch.Tensor] = {}

    def walk(prefix: str, value) -> None:
        if isinstance(value, dict):
            for k, v in value.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        elif isinstance(value, torch.Tensor):
            flat[prefix] = value

    walk("", tree)
    return flat
