"""Process-wide CUDA settings every GPU entry point wants, in one place (a no-op without CUDA).

- fp32 matrix products on TF32 tensor cores (cuDNN convolutions already default to it): the fp32 paths (master
  weights' optimizer math is elementwise, but fp32 inference, the fp32 projector and metrics are not) otherwise
  run at a fraction of the card's speed. Set through the new ``fp32_precision`` API only: mixing it with the
  legacy ``allow_tf32`` flags makes torch raise when the legacy one is read.
- ``expandable_segments`` for the caching allocator, unless the user configured it (``PYTORCH_ALLOC_CONF`` /
  ``PYTORCH_CUDA_ALLOC_CONF``): FSDP's all-gathers of varying sizes otherwise fragment memory into OOMs well below
  the card's size.
"""

from __future__ import annotations

import os

import torch

ALLOC_ENV = ("PYTORCH_ALLOC_CONF", "PYTORCH_CUDA_ALLOC_CONF")


def configure_cuda() -> bool:
    """Apply the settings above when CUDA is available; returns whether it did."""
    if not torch.cuda.is_available():
        return False
    torch.backends.cuda.matmul.fp32_precision = "tf32"
    if not any(os.environ.get(k) for k in ALLOC_ENV):
        # read by the allocator when it next grows a segment: takes effect at any time, before or after CUDA init
        torch.cuda.memory._set_allocator_settings("expandable_segments:True")
    return True
