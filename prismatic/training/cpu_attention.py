"""Attention in fp32 inside a bf16 forward on the CPU.

Under bf16 mixed precision on the CPU the matrix products of the linear layers run on the bf16 units (AVX512-BF16,
AMX: about 4x fp32's rate here), but the CPU's flash-attention kernel is slower in bf16 than in fp32, its backward
most of all: on the quick start's step the seven attention calls took longer in bf16 than the whole fp32 forward and
backward of everything else (``scripts/bench_train.py --quickstart``). :class:`FullPrecisionAttention` intercepts
``F.scaled_dot_product_attention`` wherever the model calls it (timm's towers and the Llama alike) and runs it in
fp32, returning the caller's dtype, so the products around it stay bf16 and the attention is as fast and as exact
as in an fp32 step.
"""

from __future__ import annotations

from typing import Any, Callable

import torch
import torch.nn.functional as F
from torch.overrides import TorchFunctionMode

_LOW_PRECISION = (torch.bfloat16, torch.float16)


class FullPrecisionAttention(TorchFunctionMode):
    """A torch function mode: ``scaled_dot_product_attention`` on low-precision CPU tensors computes in fp32 (with
    autocast off around it) and returns the query's dtype; every other call passes through unchanged."""

    def __torch_function__(self, func: Callable[..., Any], types: Any, args: tuple[Any, ...] = (),
                           kwargs: dict[str, Any] | None = None) -> Any:
        kwargs = kwargs or {}
        if func is not F.scaled_dot_product_attention:
            return func(*args, **kwargs)
        query = args[0] if args else kwargs["query"]
        dtype = torch.get_autocast_dtype("cpu") if torch.is_autocast_enabled("cpu") else query.dtype
        if query.device.type != "cpu" or dtype not in _LOW_PRECISION:
            return func(*args, **kwargs)
        up = [_to_fp32(a) for a in args]
        kw = {k: _to_fp32(v) for k, v in kwargs.items()}
        with torch.autocast("cpu", enabled=False):
            return func(*up, **kw).to(dtype)


def _to_fp32(value: Any) -> Any:
    """Floating tensors (query, key, value, an additive mask) to fp32; boolean masks and scalars as they are."""
    if isinstance(value, torch.Tensor) and value.is_floating_point():
        return value.float()
    return value
