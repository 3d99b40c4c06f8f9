"""FSDP2 (``fully_shard``) for Prismatic VLAs: one unit per ViT block, Llama decoder layer and projector.

``full-shard`` frees gathered parameters after each unit's forward (ZeRO-3); ``shard-grad-op`` keeps them until
the backward (ZeRO-2: more memory, fewer all-gathers). Mixed precision casts parameters to bf16 for compute and
reduces gradients in fp32, as the paper trained.

On the CPU, a world of one process has nothing to shard, so there the model stays a plain module: FSDP2 would make
every parameter a DTensor and every optimizer and clipping op a DTensor dispatch, which on the tiny models' CPU
steps is a large share of the time (``scripts/bench_train.py``). Mixed precision is then ``torch.autocast`` to bf16
over the forward (:meth:`FSDPStrategy.autocast`), with the same fp32 master weights. The losses and weights are
FSDP2's to float rounding (tests/training/test_fsdp.py); ``fsdp_at_world_size_1`` keeps FSDP2 there. A GPU keeps
FSDP2 at any world size: its memory behaviour is the one measured (``scripts/gpu_check.sh``), and a 7B step hides
the dispatch cost.
"""

from __future__ import annotations

import dataclasses
import warnings
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Iterator

import torch
import torch.nn as nn
from torch.distributed.device_mesh import init_device_mesh
from torch.distributed.fsdp import FSDPModule, MixedPrecisionPolicy, fully_shard
from timm.models.vision_transformer import Block, VisionTransformer
from transformers.models.llama.modeling_llama import LlamaDecoderLayer

from prismatic.training.cpu_attention import FullPrecisionAttention
from prismatic.training.stages import unused_modules

SHARDING = ("fsdp-full-shard", "fsdp-shard-grad-op")


@dataclass(frozen=True)
class FSDPStrategy:
    sharding: str = "fsdp-full-shard"
    mixed_precision: bool = True
    reduce_in_full_precision: bool = True
    activation_checkpointing: bool = True
    #: wrap with FSDP2 even in a world of one process (the default there is the plain module; see the docstring)
    fsdp_at_world_size_1: bool = False
    #: under mixed precision on the CPU, attention computes in fp32 (faster there than its bf16 kernel)
    cpu_attention_fp32: bool = True

    def __post_init__(self) -> None:
        if self.sharding not in SHARDING:
            raise ValueError(f"unknown train strategy {self.sharding!r}; choose one of {SHARDING}")

    def uses_fsdp(self, world_size: int, device: torch.device) -> bool:
        """Whether :meth:`shard` wraps the model with FSDP2 in a world of ``world_size`` processes on ``device``."""
        return world_size > 1 or device.type != "cpu" or self.fsdp_at_world_size_1

    def shard(self, model: nn.Module, device: torch.device, world_size: int) -> nn.Module:
        """Wrap ``model`` in place (it may be a peft model around the VLA) and return it; in a world of one CPU
        process (unless ``fsdp_at_world_size_1``) it only sets activation checkpointing and stays a plain module."""
        if self.activation_checkpointing:
            vla = model.get_base_model() if hasattr(model, "get_base_model") else model
            vla.language_model.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
            for module in model.modules():  # the towers' blocks too: at batch 32 they hold most activations
                if isinstance(module, VisionTransformer):
                    module.set_grad_checkpointing(True)
            if hasattr(model, "enable_input_require_grads") and not any(
                p.requires_grad for p in vla.language_model.get_input_embeddings().parameters()
            ):
                model.enable_input_require_grads()  # checkpointed layers need a grad-requiring input (LoRA / frozen)
        if not self.uses_fsdp(world_size, device):
            return model
        mesh = init_device_mesh(device.type, (world_size,))
        mp = MixedPrecisionPolicy(
            param_dtype=torch.bfloat16 if self.mixed_precision else None,
            reduce_dtype=torch.float32 if self.reduce_in_full_precision else None,
        )
        reshard = self.sharding == "fsdp-full-shard"
        # A unit the forward never runs is never gathered, and FSDP's post-backward then fails on it (with gradient
        # accumulation, on its missing unsharded parameter): unused blocks stay in the root unit.
        unused = {id(m) for m in unused_modules(model)}
        for module in model.modules():
            if id(module) in unused:
                continue
            if isinstance(module, (Block, LlamaDecoderLayer)) or _is_projector(module):
                fully_shard(module, mesh=mesh, mp_policy=mp, reshard_after_forward=reshard)
        # The root casts no forward input: its float arguments are the loss's token count (``num_items_in_batch``),
        # the l1 head's continuous targets (``actions``) and ``proprio``, which bf16 would round. The inner units
        # still cast theirs; the images are cast where they meet the towers' patch embedding (in the root unit).
        fully_shard(model, mesh=mesh, mp_policy=dataclasses.replace(mp, cast_forward_inputs=False),
                    reshard_after_forward=reshard)
        if mp.param_dtype is not None:
            for module in model.modules():
                if isinstance(module, VisionTransformer):
                    module.patch_embed.register_forward_pre_hook(_cast_input(mp.param_dtype))
        # FSDP2 warns on every run that the projector and the model return views (nn.Linear on a 3-D input does):
        # an in-place op on such an output would skip the unit's pre-backward hook. Nothing writes into a unit's
        # output in place here (the backward would then meet resharded parameters and fail; the two-rank
        # accumulation and resume tests run it), so the two warnings are noise in every training log.
        warnings.filterwarnings("ignore", message=r"FSDP2-wrapped module .* returned a view tensor",
                                category=UserWarning)
        return model

    @contextmanager
    def autocast(self, model: nn.Module, device: torch.device) -> Iterator[None]:
        """The context of a forward: bf16 autocast for mixed precision on a plain (one-process) model, where no
        FSDP2 policy casts the parameters; on the CPU, attention in fp32 inside either bf16 forward
        (:mod:`prismatic.training.cpu_attention`: the CPU's bf16 attention kernel is the slow one); nothing in fp32."""
        with ExitStack() as stack:
            if self.mixed_precision and not isinstance(model, FSDPModule):
                stack.enter_context(torch.autocast(device.type, dtype=torch.bfloat16))
            if self.mixed_precision and device.type == "cpu" and self.cpu_attention_fp32:
                stack.enter_context(FullPrecisionAttention())
            yield

    @staticmethod
    @contextmanager
    def no_gradient_sync(model: nn.Module, enabled: bool) -> Iterator[None]:
        """Skip gradient reduce-scatter for accumulation micro-steps (all but the last)."""
        if enabled and isinstance(model, FSDPModule):
            model.set_requires_gradient_sync(False)
            try:
                yield
            finally:
                model.set_requires_gradient_sync(True)
        else:
            yield


def _cast_input(dtype: torch.dtype) -> Callable[[nn.Module, tuple[Any, ...]], tuple[Any, ...]]:
    """A forward pre-hook casting the module's float tensor arguments to ``dtype``."""

    def hook(module: nn.Module, args: tuple[Any, ...]) -> tuple[Any, ...]:
        return tuple(a.to(dtype) if isinstance(a, torch.Tensor) and a.is_floating_point() else a for a in args)

    return hook


def _is_projector(module: nn.Module) -> bool:
    return type(module).__name__.endswith("Projector")
