"""Named model configurations (draccus choice registry): ``--model.type prism-dinosiglip-224px+7b``.

A model config names the architecture only; weights come from ``--pretrained_checkpoint`` or random init.
"""

from __future__ import annotations

from dataclasses import dataclass, field, make_dataclass
from typing import ClassVar

from draccus import ChoiceRegistry

from prismatic.conf.registry import NamedChoices


@dataclass(frozen=True)
class ModelConfig(NamedChoices, ChoiceRegistry):
    choice_kind: ClassVar[str] = "model config"

    model_id: str
    vision_backbone_id: str
    llm_backbone_id: str
    #: ``<alignment stage>+<projector>``; the projector is ``linear``, ``gelu-mlp`` or ``fused-gelu-mlp``
    arch_specifier: str
    #: ``resize-naive`` (OpenVLA), ``letterbox`` (Prismatic's default) or ``resize-crop``
    image_resize_strategy: str
    llm_max_length: int = 2048


def register_model(model_id: str, **fields: object) -> type[ModelConfig]:
    """Register ``model_id`` as a ``ModelConfig`` subclass whose defaults are ``fields``."""
    spec = [("model_id", str, field(default=model_id))] + [(k, type(v), field(default=v)) for k, v in fields.items()]
    name = "ModelConfig_" + "".join(c if c.isalnum() else "_" for c in model_id)
    cls = make_dataclass(name, spec, bases=(ModelConfig,), frozen=True)
    cls.__module__ = __name__  # so draccus resolves the field annotations here
    ModelConfig.register_subclass(model_id, cls)
    return cls


# === The paper's models ===
# OpenVLA's base VLM: fused DINOv2 + SigLIP at 224 px, fused MLP projector, Llama-2 7B, naive resize.
register_model("prism-dinosiglip-224px+7b", vision_backbone_id="dinosiglip-vit-so-224px",
               llm_backbone_id="llama2-7b-pure", arch_specifier="no-align+fused-gelu-mlp",
               image_resize_strategy="resize-naive")
register_model("prism-dinosiglip-384px+7b", vision_backbone_id="dinosiglip-vit-so-384px",
               llm_backbone_id="llama2-7b-pure", arch_specifier="no-align+fused-gelu-mlp",
               image_resize_strategy="resize-naive")
# The SigLIP-only VLM of the paper's fine-tuning and quantization studies (section 5.3).
register_model("siglip-224px+7b", vision_backbone_id="siglip-vit-so400m", llm_backbone_id="vicuna-v15-7b",
               arch_specifier="no-align+gelu-mlp", image_resize_strategy="letterbox")
register_model("dinov2-224px+7b", vision_backbone_id="dinov2-vit-l", llm_backbone_id="vicuna-v15-7b",
               arch_specifier="no-align+gelu-mlp", image_resize_strategy="letterbox")

# === The inference benchmark's perf-sized model: the 7B's real vision towers, a small Llama of the same layout ===
register_model("prism-dinosiglip-224px+perf-llama", vision_backbone_id="dinosiglip-vit-so-224px",
               llm_backbone_id="perf-llama", arch_specifier="no-align+fused-gelu-mlp",
               image_resize_strategy="resize-naive")

# === Tiny CPU models: the same classes, a few blocks of small width ===
register_model("tiny-dinosiglip+tiny-llama", vision_backbone_id="tiny-dinosiglip-vit", llm_backbone_id="tiny-llama",
               arch_specifier="no-align+fused-gelu-mlp", image_resize_strategy="resize-naive", llm_max_length=512)
register_model("tiny-siglip+tiny-llama", vision_backbone_id="tiny-siglip-vit", llm_backbone_id="tiny-llama",
               arch_specifier="no-align+gelu-mlp", image_resize_strategy="letterbox", llm_max_length=512)
