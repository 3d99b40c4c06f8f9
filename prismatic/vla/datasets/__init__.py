"""The VLA data pipeline: RLDS / Open X-Embodiment datasets read with tensorflow-datasets, fed to PyTorch.

Nothing is imported eagerly: ``import prismatic.vla.datasets.statistics_file`` (used by inference code) pulls in neither
TensorFlow nor torch, and TensorFlow loads only when an RLDS pipeline is built. The names below resolve lazily.
"""

from __future__ import annotations

from prismatic.util.lazy import lazy_exports

_EXPORTS = {
    "RLDSDataset": "prismatic.vla.datasets.datasets",
    "RLDSBatchTransform": "prismatic.vla.datasets.datasets",
    "PaddedCollatorForActionPrediction": "prismatic.vla.datasets.datasets",
    "IGNORE_INDEX": "prismatic.vla.datasets.datasets",
    "NormalizationType": "prismatic.vla.normalization",
    "normalize": "prismatic.vla.normalization",
    "unnormalize_actions": "prismatic.vla.normalization",
    "save_dataset_statistics": "prismatic.vla.datasets.statistics_file",
    "load_dataset_statistics": "prismatic.vla.datasets.statistics_file",
    "select_statistics": "prismatic.vla.datasets.statistics_file",
    "center_crop": "prismatic.vla.image_ops",
    "rotate_180": "prismatic.vla.image_ops",
    "make_dataset_from_rlds": "prismatic.vla.datasets.rlds.dataset",
    "make_interleaved_dataset": "prismatic.vla.datasets.rlds.dataset",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
