"""An exponential moving average (EMA) of the trained weights, kept beside the run and exported instead of them.

After every optimizer step each trainable parameter's shadow moves toward it::

    decay_t = min(decay, (1 + t) / (10 + t))        # t: optimizer steps taken so far
    shadow <- decay_t * shadow + (1 - decay_t) * param

The warm-up term (as in timm's and TF's EMA) keeps the average from being dominated by the random start in a short
run. Only trainable parameters get a shadow (under LoRA, the adapters; the frozen base is the same in both), and each
shadow is a clone of the parameter as this rank holds it, so under FSDP2 it is a DTensor shard: the average costs one
fp32 copy of the trainable parameters split across ranks, is saved in the same DCP checkpoint (``ema.<name>``) and
resumes exactly. ``torch.optim.swa_utils.AveragedModel`` and timm's ``ModelEma`` deep-copy the whole module instead,
which under FSDP2 copies its hooks and under LoRA the frozen base as well.
"""

from __future__ import annotations

import torch
import torch.nn as nn

#: the prefix of the average's entries in a checkpoint's DCP state
EMA_KEY = "ema"


def ema_decay_at(decay: float, step: int) -> float:
    """The decay used for the update after ``step`` optimizer steps have been taken (``step`` >= 1)."""
    return min(decay, (1 + step) / (10 + step))


class WeightEMA:
    """Shadows of ``model``'s trainable parameters, keyed by the parameter names of ``model.named_parameters()``."""

    def __init__(self, model: nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"EMA decay must be in (0, 1), got {decay}; use e.g. 0.999, or leave it unset for none")
        self.decay = decay
        self._params = {n: p for n, p in model.named_parameters() if p.requires_grad}
        self.shadow = {n: p.detach().clone() for n, p in self._params.items()}

    @torch.no_grad()
    def update(self, step: int) -> None:
        """Move every shadow toward its parameter after optimizer step ``step`` (1 for the first)."""
        weight = 1.0 - ema_decay_at(self.decay, step)
        names = list(self._params)
        torch._foreach_lerp_([self.shadow[n] for n in names], [self._params[n].detach() for n in names], weight)

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The shadows by parameter name (DTensor shards under FSDP2, so DCP saves and loads them per rank)."""
        return self.shadow
