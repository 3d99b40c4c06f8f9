"""OpenVLA on Prismatic VLMs. Importing the package registers its HF classes with transformers' Auto classes."""

from prismatic.models.registration import register_auto_classes

register_auto_classes()

__version__ = "0.1.0"
