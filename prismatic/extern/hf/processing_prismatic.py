"""Released import path; the processors live in :mod:`prismatic.models.processing_prismatic`."""

from prismatic.models.processing_prismatic import PrismaticImageProcessor, PrismaticProcessor

__all__ = ["PrismaticImageProcessor", "PrismaticProcessor"]
