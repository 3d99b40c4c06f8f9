"""Which parameters a training stage updates (the paper's section 5.3), and LoRA through peft.

- ``full``: everything (the paper's default for pretraining and fine-tuning).
- ``frozen-vision``: all but the vision backbone.
- ``last-layer``: the LLM's last decoder layer, final norm, token embeddings and LM head.
- ``sandwich``: vision backbone + projector + the ``last-layer`` set.
- ``lora``: low-rank adapters on every linear layer (LM head included, as the paper counts), base frozen.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch.nn as nn

from prismatic.models.action_heads import CONTINUOUS_HEADS

STAGES = ("full", "frozen-vision", "last-layer", "sandwich", "lora")


@dataclass(frozen=True)
class LoRAConfig:
    rank: int = 32
    alpha: int | None = None  # defaults to min(rank, 16), as the OpenVLA LoRA recipe
    dropout: float = 0.0
    init: str = "gaussian"


def _last_layer_params(model: nn.Module) -> list[nn.Parameter]:
    lm = model.language_model
    return [*lm.model.layers[-1].parameters(), *lm.model.norm.parameters(), *lm.get_input_embeddings().parameters(),
            *lm.get_output_embeddings().parameters()]


#: Modules of OpenVLA-OFT-style models that a released checkpoint lacks: new, so every stage trains them in full.
NEW_MODULES = ("action_head", "proprio_projector")


def new_modules(model: nn.Module) -> list[str]:
    return [name for name in NEW_MODULES if hasattr(model, name)]


def linear_module_names(model: nn.Module) -> list[str]:
    """Every ``nn.Linear`` of the VLM, by full name (peft's ``all-linear`` would skip the LM head); the
    :data:`NEW_MODULES` are left out: they train in full."""
    return [name for name, module in model.named_modules()
            if isinstance(module, nn.Linear) and not name.startswith(NEW_MODULES)]


def apply_stage(model: nn.Module, stage: str, lora: LoRAConfig | None = None) -> nn.Module:
    """Set ``requires_grad`` for ``stage``; for ``lora`` returns the peft-wrapped model."""
    if stage not in STAGES:
        raise ValueError(f"unknown training stage {stage!r}; choose one of {STAGES}")
    if stage == "lora":
        from peft import LoraConfig, get_peft_model

        lora = lora or LoRAConfig()
        peft_cfg = LoraConfig(
            r=lora.rank, lora_alpha=lora.alpha if lora.alpha is not None else min(lora.rank, 16),
            lora_dropout=lora.dropout, target_modules=linear_module_names(model), init_lora_weights=lora.init,
            modules_to_save=new_modules(model) or None,
        )
        return get_peft_model(model, peft_cfg)

    trainable: list[nn.Parameter]
    if stage == "full":
        trainable = list(model.parameters())
    elif stage == "frozen-vision":
        trainable = [*model.projector.parameters(), *model.language_model.parameters()]
    elif stage == "last-layer":
        trainable = _last_layer_params(model)
    else:  # sandwich
        trainable = [*model.vision_backbone.parameters(), *model.projector.parameters(), *_last_layer_params(model)]
    trainable += [p for name in new_modules(model) for p in getattr(model, name).parameters()]
    keep = {id(p) for p in trainable}
    for p in model.parameters():
        p.requires_grad_(id(p) in keep)
    return model


def unused_modules(model: nn.Module) -> list[nn.Module]:
    """Modules the VLA's forward never runs: in each timm ViT the last block (features come from the
    second-to-last, SPEC §1), the final norm and the pooling / classifier head; with a continuous head (``l1``, ``flow``), the LM
    head (actions come from the head's MLP; the flow head's too). Kept for the checkpoint format."""
    from timm.models.vision_transformer import VisionTransformer

    out: list[nn.Module] = []
    for module in model.modules():
        if isinstance(module, VisionTransformer):
            out.append(module.blocks[-1])
            out.extend(m for m in (module.norm, module.fc_norm, getattr(module, "attn_pool", None), module.head)
                       if isinstance(m, nn.Module))
        elif getattr(getattr(module, "config", None), "action_head", None) in CONTINUOUS_HEADS and hasattr(
                module, "language_model"):
            out.append(module.language_model.get_output_embeddings())
    return out


def freeze_unused_parameters(model: nn.Module) -> int:
    """Freeze the parameters of :func:`unused_modules` (they never get a gradient, so an optimizer would hold
    no state for them and a sharded checkpoint could not be matched); returns how many were frozen."""
    n = 0
    for module in unused_modules(model):
        for p in module.parameters():
            if p.requires_grad:
                p.requires_grad_(False)
                n += p.numel()
    return n


def count_parameters(model: nn.Module) -> tuple[int, int]:
    """``(total, trainable)``; LoRA models count the base weights plus adapters in ``total``."""
    total = sum(p.numel() for p in model.parameters())
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    return total, trainable
