"""AdamW with decay / no-decay parameter groups and the learning-rate schedules of the paper and Prismatic."""

from __future__ import annotations

import math

import torch
import torch.nn as nn

SCHEDULES = ("constant", "linear-warmup+cosine-decay")


def build_optimizer(model: nn.Module, lr: float, weight_decay: float, fused: bool = True) -> torch.optim.AdamW:
    """Biases, norms and other 1-D parameters take no weight decay.

    ``fused``: torch's fused AdamW kernel (CPU and CUDA), one call per step instead of a dozen operations per
    parameter; under FSDP2 each of those operations is a DTensor dispatch, which made the default implementation
    about an eighth of a step of the quick start's tiny model on the CPU (``scripts/bench_train.py`` has the row).
    The update is AdamW's either way, up to floating-point rounding."""
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        if p.requires_grad:
            (no_decay if p.ndim <= 1 or name.endswith(".bias") else decay).append(p)
    groups = [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    return torch.optim.AdamW([g for g in groups if g["params"]], lr=lr, fused=fused)


def build_scheduler(optimizer: torch.optim.Optimizer, schedule: str, warmup_steps: int, total_steps: int
                    ) -> torch.optim.lr_scheduler.LambdaLR:
    """``constant`` (OpenVLA: fixed learning rate, no warm-up) or linear warm-up then cosine decay to 0.

    Not transformers' ``get_constant_schedule_with_warmup`` / ``get_cosine_schedule_with_warmup``, whose factors
    differ (pinned by ``tests/training/test_optim.py``), and resumed runs and the quick start's results depend on
    these: (1) their warm-up is ``step / warmup_steps``, so the first step trains at learning rate 0 and every warm-up
    step lags ours (``(step + 1) / warmup_steps``) by one; (2) their cosine is not clamped at ``total_steps``: past it
    the factor rises again (back to 1 at twice the decay length), where ours stays at 0 -- and a run may pass its
    estimated ``total_steps`` (epoch-based stopping, or a resume with a larger ``max_steps``). Without warm-up and
    up to ``total_steps`` the factors are the same.
    """
    if schedule not in SCHEDULES:
        raise ValueError(f"unknown lr schedule {schedule!r}; choose one of {SCHEDULES}")

    def factor(step: int) -> float:
        if warmup_steps and step < warmup_steps:
            return (step + 1) / warmup_steps
        if schedule == "constant":
            return 1.0
        progress = min(1.0, (step - warmup_steps) / max(1, total_steps - warmup_steps))
        return 0.5 * (1.0 + math.cos(math.pi * progress))

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
