"""Inference precision per part of the model: the vision towers with the projector, and the LLM with its heads.

``fp32``, ``bf16`` and ``fp16`` cast weights; ``int8`` / ``int4`` quantize the linear layers with bitsandbytes while
loading (:func:`prismatic.models.checkpoint.load_checkpoint`). ``w8a8`` is the CPU's int8 path
(:mod:`prismatic.models.w8a8`): every linear layer of the part gets int8 weights and quantizes its input to int8 on
each call, so the matrix products run on the int8 dot-product units (AVX512-VNNI, AMX-INT8); norms and GELU stay
fp32, the towers' attention runs in bf16 where the CPU has bf16 units. It needs no calibration data and works after
loading, like a cast. The parts may differ, e.g. bf16 towers (three quarters of a CPU query's time) in front of an
fp32 LLM: the model casts activations where the parts meet. On the CPU, bf16 is fast only with AVX512-BF16 or AMX
units (:func:`cpu_bf16_report` says whether this one has them).
"""

from __future__ import annotations

import functools
from pathlib import Path

import torch
import torch.nn as nn

from prismatic.models.w8a8 import is_w8a8, quantize_w8a8  # noqa: F401 (part of this module's interface)

DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}
QUANTIZED = ("int8", "int4")
#: int8 weights and dynamically quantized int8 activations on the CPU (:func:`quantize_w8a8`).
W8A8 = "w8a8"
CASTS = (*DTYPES, W8A8)  # what set_precision applies after loading
PRECISIONS = (*CASTS, *QUANTIZED)


def check_precision(name: str, what: str = "precision") -> str:
    if name not in PRECISIONS:
        raise ValueError(f"unknown {what} {name!r}; use one of {list(PRECISIONS)}")
    return name


def vision_modules(model: nn.Module) -> list[nn.Module]:
    """The towers and the projector that maps their patches into the LLM."""
    return [model.vision_backbone, model.projector]


def llm_modules(model: nn.Module) -> list[nn.Module]:
    """The LLM and what reads or feeds its hidden states (action head, state projector)."""
    return [m for m in (model.language_model, getattr(model, "action_head", None),
                        getattr(model, "proprio_projector", None)) if m is not None]


def set_precision(model: nn.Module, vision: str | None = None, llm: str | None = None) -> nn.Module:
    """Cast the vision part and / or the LLM part of an unquantized model to ``fp32`` / ``bf16`` / ``fp16``, or
    quantize its linear layers to ``w8a8`` (CPU)."""
    for name, modules in ((vision, vision_modules(model)), (llm, llm_modules(model))):
        if name is None:
            continue
        if name not in CASTS:
            raise ValueError(f"set_precision applies {list(CASTS)}; {name!r} is chosen at load time "
                             f"(load_checkpoint(load_in_8bit=...) / deploy.py --load_in_8bit)")
        for module in modules:
            if name == W8A8:
                quantize_w8a8(module)
            elif is_w8a8(module):
                raise ValueError(f"this part is already w8a8-quantized, which cannot be undone; load the checkpoint "
                                 f"again to run it in {name}")
            else:
                module.to(DTYPES[name])
    return model


def part_precisions(model: nn.Module) -> dict[str, str]:
    """``{"vision": ..., "llm": ...}`` as the weights are now (``int8`` / ``int4`` for bitsandbytes layers)."""
    def of(modules: list[nn.Module]) -> str:
        if any(is_w8a8(module) for module in modules):
            return W8A8
        kinds = {type(m).__name__ for module in modules for m in module.modules()}
        if kinds & {"Linear4bit", "LinearNF4", "LinearFP4"}:
            return "int4"
        if "Linear8bitLt" in kinds:
            return "int8"
        dtype = next(p.dtype for module in modules for p in module.parameters() if p.is_floating_point())
        return {v: k for k, v in DTYPES.items()}.get(dtype, str(dtype))

    return {"vision": of(vision_modules(model)), "llm": of(llm_modules(model))}


def input_dtype(module: nn.Module) -> torch.dtype:
    """The float dtype ``module`` computes in: its first float parameter's, or fp32 when it has none (a w8a8 MLP,
    whose weights are packed int8 and whose inputs are fp32)."""
    return next((p.dtype for p in module.parameters() if p.is_floating_point()), torch.float32)


@functools.cache  # the CPU does not change under a running process; loading a model asks once per part
def _cpuinfo(key: str) -> str:
    """The value of ``key`` in the first processor's ``/proc/cpuinfo`` entry ("" where there is none)."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return ""
    line = next((ln for ln in lines if ln.startswith(key)), "")
    return line.partition(":")[2].strip()


def cpu_flags() -> set[str]:
    return set(_cpuinfo("flags").split())


def cpu_model_name() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` (``platform.processor()`` elsewhere)."""
    import platform

    return _cpuinfo("model name") or platform.processor() or platform.machine()


def cpu_int8_report() -> tuple[bool, str]:
    """Whether this CPU has int8 dot-product units (what makes ``w8a8`` fast), and one line that says so."""
    flags = cpu_flags()
    units = [name for flag, name in (("amx_int8", "AMX-INT8"), ("avx512_vnni", "AVX512-VNNI"), ("avx_vnni", "AVX-VNNI"))
             if flag in flags]
    if units:
        return True, f"int8 on this CPU: fast ({' and '.join(units)})"
    return False, "int8 on this CPU: no VNNI or AMX units, so w8a8 will gain little over fp32"


def cpu_bf16_report() -> tuple[bool, str]:
    """Whether this CPU multiplies bf16 matrices in hardware, and one line that says so."""
    flags = cpu_flags()
    units = [name for flag, name in (("amx_bf16", "AMX"), ("avx512_bf16", "AVX512-BF16")) if flag in flags]
    if units:
        return True, f"bf16 on this CPU: fast ({' and '.join(units)})"
    return False, ("bf16 on this CPU: slow (no AVX512-BF16 or AMX units, so bf16 matmuls are emulated and usually "
                   "slower than fp32); use fp32 here, or bf16 on a GPU")
