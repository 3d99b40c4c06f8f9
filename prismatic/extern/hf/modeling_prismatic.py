"""Released import path; the model lives in :mod:`prismatic.models.modeling_prismatic`."""

from prismatic.models.modeling_prismatic import (
    OpenVLAForActionPrediction,
    PrismaticCausalLMOutputWithPast,
    PrismaticForConditionalGeneration,
    PrismaticPreTrainedModel,
)

__all__ = [
    "OpenVLAForActionPrediction",
    "PrismaticCausalLMOutputWithPast",
    "PrismaticForConditionalGeneration",
    "PrismaticPreTrainedModel",
]
