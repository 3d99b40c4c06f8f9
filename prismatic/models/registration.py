"""Register the Prismatic / OpenVLA classes with transformers' Auto classes.

After this, the released model card's snippet runs on a local directory without ``trust_remote_code``. In
transformers 5 ``AutoModelForVision2Seq`` is gone; ``AutoModelForImageTextToText`` is its successor, and the old
name is registered too wherever the installed transformers still has it.
"""

from __future__ import annotations

import transformers
from transformers import AutoConfig, AutoImageProcessor, AutoModelForCausalLM, AutoModelForImageTextToText, AutoProcessor

from prismatic.models.configuration_prismatic import OpenVLAConfig, PrismaticConfig
from prismatic.models.modeling_prismatic import OpenVLAForActionPrediction, PrismaticForConditionalGeneration
from prismatic.models.processing_prismatic import PrismaticImageProcessor, PrismaticProcessor

_registered = False


def register_auto_classes() -> None:
    """Idempotent: safe to call from every entry point."""
    global _registered
    if _registered:
        return
    model_autos = [AutoModelForImageTextToText, AutoModelForCausalLM]
    if hasattr(transformers, "AutoModelForVision2Seq"):
        model_autos.append(transformers.AutoModelForVision2Seq)
    for config_cls, model_cls in ((PrismaticConfig, PrismaticForConditionalGeneration), (OpenVLAConfig, OpenVLAForActionPrediction)):
        AutoConfig.register(config_cls.model_type, config_cls, exist_ok=True)
        for auto in model_autos:
            auto.register(config_cls, model_cls, exist_ok=True)
        AutoImageProcessor.register(
            config_cls, image_processor_classes={"pil": PrismaticImageProcessor, "torchvision": PrismaticImageProcessor},
            exist_ok=True,
        )
        AutoProcessor.register(config_cls, PrismaticProcessor, exist_ok=True)
    _registered = True
