"""The VLA: configuration, modeling and processing of the Prismatic VLM and OpenVLA (HF ``PreTrainedModel``
classes, one implementation for training, checkpoints and inference), with their vision backbones, LLM
backbones and projectors. Nothing here knows of training, datasets or HTTP."""

from prismatic.models.configuration_prismatic import OpenVLAConfig, PrismaticConfig
from prismatic.models.modeling_prismatic import (
    OpenVLAForActionPrediction,
    PrismaticForConditionalGeneration,
    PrismaticPreTrainedModel,
)
from prismatic.models.processing_prismatic import PrismaticImageProcessor, PrismaticProcessor
from prismatic.models.registration import register_auto_classes

__all__ = [
    "OpenVLAConfig",
    "OpenVLAForActionPrediction",
    "PrismaticConfig",
    "PrismaticForConditionalGeneration",
    "PrismaticImageProcessor",
    "PrismaticPreTrainedModel",
    "PrismaticProcessor",
    "register_auto_classes",
]
