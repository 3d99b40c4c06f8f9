"""Our learning-rate factors against transformers' schedules: the same where they agree, and the two differences
that keep ours (``build_scheduler``'s docstring): warm-up one step earlier, and no rise past ``total_steps``; the
fused AdamW of ``build_optimizer`` against torch's default implementation."""

from __future__ import annotations

import math

import pytest
import torch
from transformers import get_constant_schedule_with_warmup, get_cosine_schedule_with_warmup

from prismatic.training.optim import build_scheduler

COSINE = "linear-warmup+cosine-decay"


def _factors(scheduler, steps: int) -> list[float]:
    out = []
    for _ in range(steps):
        out.append(scheduler.get_last_lr()[0])
        scheduler.optimizer.step()
        scheduler.step()
    return out


def _optimizer() -> torch.optim.Optimizer:
    return torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0)


def _ours(schedule: str, warmup: int, total: int, steps: int) -> list[float]:
    return _factors(build_scheduler(_optimizer(), schedule, warmup, total), steps)


@pytest.mark.parametrize("total", [1, 10, 137])
def test_without_warmup_the_cosine_equals_transformers_up_to_total_steps(total: int) -> None:
    ours = _ours(COSINE, 0, total, total + 1)
    theirs = _factors(get_cosine_schedule_with_warmup(_optimizer(), 0, total), total + 1)
    assert ours == pytest.approx(theirs, abs=1e-12)
    assert _ours("constant", 0, total, total + 5) == [1.0] * (total + 5)
    assert _factors(get_constant_schedule_with_warmup(_optimizer(), 0), total + 5) == [1.0] * (total + 5)


@pytest.mark.parametrize(("warmup", "total"), [(1, 10), (3, 10), (50, 500)])
def test_warmup_is_one_step_ahead_of_transformers(warmup: int, total: int) -> None:
    steps = total + 1
    for schedule, theirs_fn in ((COSINE, lambda o: get_cosine_schedule_with_warmup(o, warmup, total)),
                                ("constant", lambda o: get_constant_schedule_with_warmup(o, warmup))):
        ours, theirs = _ours(schedule, warmup, total, steps), _factors(theirs_fn(_optimizer()), steps)
        assert theirs[0] == 0.0 and ours[0] == pytest.approx(1 / warmup)  # theirs trains its first step at lr 0
        assert ours[:warmup] == pytest.approx(theirs[1:warmup + 1], abs=1e-12)
        assert ours[warmup:] == pytest.approx(theirs[warmup:], abs=1e-12)  # then the same


def test_past_total_steps_ours_stays_at_zero_where_transformers_rises_again() -> None:
    ours = _ours(COSINE, 0, 10, 20)
    theirs = _factors(get_cosine_schedule_with_warmup(_optimizer(), 0, 10), 20)
    assert ours[10:] == [0.0] * 10
    assert theirs[15] == pytest.approx(0.5 * (1 + math.cos(math.pi * 1.5)))  # 0.5, on its way back to 1


def test_the_fused_adamw_makes_the_default_implementations_updates() -> None:
    """``build_optimizer`` builds the fused kernel; over a few steps with weight decay on one group and not on the
    other it moves the weights as torch's default AdamW does (to rounding), and keeps the two groups."""
    from prismatic.training.optim import build_optimizer

    torch.manual_seed(0)
    models = [torch.nn.Sequential(torch.nn.Linear(6, 5), torch.nn.LayerNorm(5), torch.nn.Linear(5, 2))
              for _ in range(2)]
    models[1].load_state_dict(models[0].state_dict())
    initial = [p.detach().clone() for p in models[0].parameters()]
    optimizers = [build_optimizer(models[0], 1e-2, 0.1), build_optimizer(models[1], 1e-2, 0.1, fused=False)]
    assert optimizers[0].defaults["fused"] and not optimizers[1].defaults["fused"]
    assert [g["weight_decay"] for g in optimizers[0].param_groups] == [0.1, 0.0]
    for _ in range(5):
        x = torch.randn(8, 6)
        for model, optimizer in zip(models, optimizers):
            model(x).square().mean().backward()
            optimizer.step()
            optimizer.zero_grad()
    for a, b, a0 in zip(models[0].parameters(), models[1].parameters(), initial):
        assert (a - a0).abs().max() > 1e-3  # moved
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
