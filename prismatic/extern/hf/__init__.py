"""The import path of the released OpenVLA code (``prismatic.extern.hf``), kept so that code written against the
release and its forks runs unchanged. The model itself lives in :mod:`prismatic.models`; these modules only
re-export it."""

from prismatic.models import (
    OpenVLAConfig,
    OpenVLAForActionPrediction,
    PrismaticConfig,
    PrismaticForConditionalGeneration,
    PrismaticImageProcessor,
    PrismaticPreTrainedModel,
    PrismaticProcessor,
)

__all__ = [
    "OpenVLAConfig",
    "OpenVLAForActionPrediction",
    "PrismaticConfig",
    "PrismaticForConditionalGeneration",
    "PrismaticImageProcessor",
    "PrismaticPreTrainedModel",
    "PrismaticProcessor",
]
