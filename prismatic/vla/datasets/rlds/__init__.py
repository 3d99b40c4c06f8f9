"""The ``rlds`` storage format: :mod:`.reader` (a prepared tfds dataset as the pipeline's
:class:`~prismatic.vla.datasets.pipeline.formats.EpisodeSource`), :mod:`.writer` (episodes -> RLDS),
:mod:`.convert` (a folder of episodes -> RLDS) and :mod:`.tiny_datasets` (the small datasets the tests and the
benchmarks write).

The release's paths keep working: ``prismatic.vla.datasets.rlds.make_interleaved_dataset`` /
``make_dataset_from_rlds`` (the format-agnostic pipeline, :mod:`prismatic.vla.datasets.pipeline.dataset`) and
``prismatic.vla.datasets.rlds.oxe`` (the dataset registry, :mod:`prismatic.vla.datasets.oxe`). Nothing heavy is
imported until a name is used.
"""

from __future__ import annotations

from prismatic.util.lazy import lazy_exports

_EXPORTS = {
    "make_interleaved_dataset": "prismatic.vla.datasets.pipeline.dataset",
    "make_dataset_from_rlds": "prismatic.vla.datasets.pipeline.dataset",
}

__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
