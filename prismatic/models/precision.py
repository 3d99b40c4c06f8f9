"""Inference precision per part of the model: the vision towers with the projector, and the LLM with its heads.

``fp32``, ``bf16`` and ``fp16`` cast weights; ``int8`` / ``int4`` quantize the linear layers with bitsandbytes while
loading (:func:`prismatic.models.checkpoint.load_checkpoint`). The parts may differ, e.g. bf16 towers (three quarters
of a CPU query's time) in front of an fp32 LLM: the model casts activations where the parts meet. On the CPU, bf16 is
fast only with AVX512-BF16 or AMX units (:func:`cpu_bf16_report` says whether this one has them).
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn as nn

DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}
QUANTIZED = ("int8", "int4")
PRECISIONS = (*DTYPES, *QUANTIZED)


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
    """Cast the vision part and / or the LLM part of an unquantized model to ``fp32`` / ``bf16`` / ``fp16``."""
    for name, modules in ((vision, vision_modules(model)), (llm, llm_modules(model))):
        if name is None:
            continue
        if name not in DTYPES:
            raise ValueError(f"set_precision casts to {list(DTYPES)}; {name!r} is chosen at load time "
                             f"(load_checkpoint(load_in_8bit=...) / deploy.py --precision {name})")
        for module in modules:
            module.to(DTYPES[name])
    return model


def part_precisions(model: nn.Module) -> dict[str, str]:
    """``{"vision": ..., "llm": ...}`` as the weights are now (``int8`` / ``int4`` for bitsandbytes layers)."""
    def of(modules: list[nn.Module]) -> str:
        kinds = {type(m).__name__ for module in modules for m in module.modules()}
        if kinds & {"Linear4bit", "LinearNF4", "LinearFP4"}:
            return "int4"
        if "Linear8bitLt" in kinds:
            return "int8"
        dtype = next(p.dtype for module in modules for p in module.parameters() if p.is_floating_point())
        return {v: k for k, v in DTYPES.items()}.get(dtype, str(dtype))

    return {"vision": of(vision_modules(model)), "llm": of(llm_modules(model))}


def cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    line = next((ln for ln in text.splitlines() if ln.startswith("flags")), "")
    return set(line.partition(":")[2].split())


def cpu_bf16_report() -> tuple[bool, str]:
    """Whether this CPU multiplies bf16 matrices in hardware, and one line that says so."""
    flags = cpu_flags()
    units = [name for flag, name in (("amx_bf16", "AMX"), ("avx512_bf16", "AVX512-BF16")) if flag in flags]
    if units:
        return True, f"bf16 on this CPU: fast ({' and '.join(units)})"
    return False, ("bf16 on this CPU: slow (no AVX512-BF16 or AMX units, so bf16 matmuls are emulated and usually "
                   "slower than fp32); use fp32 here, or bf16 on a GPU")
