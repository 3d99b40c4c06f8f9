"""Released import path; the configuration lives in :mod:`prismatic.models.configuration_prismatic`."""

from prismatic.models.configuration_prismatic import OpenVLAConfig, PrismaticConfig

__all__ = ["OpenVLAConfig", "PrismaticConfig"]
