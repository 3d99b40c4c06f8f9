"""The OXE / LIBERO dataset registry; importing this package registers every dataset and named mixture.

Users add their own datasets with :func:`register_dataset` (see :mod:`.registry`); the built-in ones live in
:mod:`.configs` (camera / state keys), :mod:`.transforms` (raw trajectory -> 7-D action schema) and
:mod:`.mixtures` (named mixtures and their sampling weights).
"""

from prismatic.vla.datasets.oxe import configs, mixtures  # noqa: F401  (import registers the built-ins)
from prismatic.vla.datasets.oxe.mixtures import sampling_weights
from prismatic.vla.datasets.oxe.registry import (
    OXE_DATASET_CONFIGS,
    OXE_NAMED_MIXTURES,
    OXE_STANDARDIZATION_TRANSFORMS,
    ActionEncoding,
    StandardizationTransform,
    StateEncoding,
    Trajectory,
    get_dataset_config,
    get_mixture,
    import_dataset_module,
    register_dataset,
    register_mixture,
)

__all__ = [
    "OXE_DATASET_CONFIGS",
    "OXE_NAMED_MIXTURES",
    "OXE_STANDARDIZATION_TRANSFORMS",
    "ActionEncoding",
    "StandardizationTransform",
    "StateEncoding",
    "Trajectory",
    "get_dataset_config",
    "get_mixture",
    "import_dataset_module",
    "register_dataset",
    "register_mixture",
    "sampling_weights",
]
