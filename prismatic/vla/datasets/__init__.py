"""The VLA data pipeline: datasets in any storage format, one tf.data pipeline, fed to PyTorch.

Layout: :mod:`.pipeline` (format-agnostic: the format interface, the common schema, statistics, transforms,
mixtures, one :class:`~.pipeline.config.DataConfig`), one package per storage format behind that interface
(:mod:`.rlds`, :mod:`.lerobot`), the dataset registry (:mod:`.oxe`), the PyTorch side (:mod:`.datasets`), and what
connects formats (:mod:`.convert_formats`).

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
    "make_dataset_from_rlds": "prismatic.vla.datasets.pipeline.dataset",
    "make_interleaved_dataset": "prismatic.vla.datasets.pipeline.dataset",
    "DataConfig": "prismatic.vla.datasets.pipeline.config",
    "EpisodeSource": "prismatic.vla.datasets.pipeline.formats",
    "register_format": "prismatic.vla.datasets.pipeline.formats",
    "rlds_to_lerobot": "prismatic.vla.datasets.convert_formats",
    "lerobot_to_rlds": "prismatic.vla.datasets.convert_formats",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
