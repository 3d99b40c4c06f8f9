"""Inference precision per part of the model: the vision towers with the projector, and the LLM with its heads.

``fp32``, ``bf16`` and ``fp16`` cast weights; ``int8`` / ``int4`` quantize the linear layers with bitsandbytes while
loading (:func:`prismatic.models.checkpoint.load_checkpoint`). ``w8a8`` is the CPU's int8 path
(:mod:`prismatic.models.w8a8`): every linear layer of the part gets int8 weights and quantizes its input to int8 on
each call, so the matrix products run on the int8 dot-product units (AVX512-VNNI, AMX-INT8); norms and GELU stay
fp32, the towers' attention runs in bf16 where the CPU has bf16 units. It needs no calibration data and works after
loading, like a cast. The parts may differ, e.g. bf16 towers (three quarters of a CPU query's time) in front of an
fp32 LLM: the model casts activations where the parts meet. On the CPU, bf16 is fast only with AVX512-BF16 or AMX
units (:func:`~prismatic.util.cpu.cpu_bf16_report` says whether this one has them).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn

from prismatic.models.w8a8 import is_w8a8, quantize_w8a8  # noqa: F401 (part of this module's interface)
# the CPU's matrix units, which decide whether bf16 / w8a8 are fast here (the names this module always offered)
from prismatic.util.cpu import cpu_bf16_report, cpu_flags, cpu_int8_report, cpu_model_name  # noqa: F401

DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}
QUANTIZED = ("int8", "int4")
#: int8 weights and dynamically quantized int8 activations on the CPU (:func:`quantize_w8a8`).
W8A8 = "w8a8"
CASTS = (*DTYPES, W8A8)  # what set_precision applies after loading
PRECISIONS = (*CASTS, *QUANTIZED)


@dataclass(frozen=True)
class PrecisionVariant:
    """One way of running a model for inference: the vision part's and the LLM part's precision (each one of
    :data:`CASTS`) and eager or compiled decoding. Its name, ``PRECISION[/LLM_PRECISION][+compile]`` (``bf16``,
    ``bf16/fp32``, ``w8a8+compile``), is what the stage benchmark and the Meta-World inference-variant evaluation
    take on their command lines."""

    vision: str
    llm: str
    compiled: bool

    @classmethod
    def parse(cls, name: str) -> PrecisionVariant:
        """The variant a name spells (one precision for both parts unless ``/`` names the LLM's)."""
        base, plus, rest = name.partition("+")
        if plus and rest != "compile":
            raise ValueError(f"variant {name!r}: only '+compile' may follow the precision")
        vision, _, llm = base.partition("/")
        for p in (vision, llm or vision):
            if p not in CASTS:
                raise ValueError(f"variant {name!r}: precision {p!r} is not one of {list(CASTS)}")
        return cls(vision, llm or vision, bool(plus))

    @property
    def name(self) -> str:
        """The variant's name, as :meth:`parse` reads it."""
        base = self.vision if self.vision == self.llm else f"{self.vision}/{self.llm}"
        return base + ("+compile" if self.compiled else "")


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
