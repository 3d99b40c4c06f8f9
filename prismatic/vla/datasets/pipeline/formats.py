"""What the pipeline needs of a storage format, declared once: :class:`EpisodeSource`, and the table of formats.

A dataset's registry config names its format (``"format": "rlds"``, the default, or ``"lerobot"``);
:func:`open_source` opens it as an :class:`EpisodeSource`, and everything after that (standardization, filters,
statistics and their cache, normalization, chunking, interleaving, sharding, resume) is the format-agnostic
pipeline in this package. A third format (say HDF5 as LIBERO and robomimic store it) is one new folder with a class
that implements :class:`EpisodeSource` and an ``open`` function, registered with :func:`register_format`; it
imports only this module (and :mod:`.tf_setup` for ``tf``).

The built-in formats are named here by module path and imported on first use, so reading RLDS never imports the
LeRobot reader and the other way round.
"""

from __future__ import annotations

import importlib
import os
from typing import Any, Callable, Mapping, Optional, Protocol, runtime_checkable

#: A split of one source: whatever its ``select_split`` returns (a tfds split string, a list of episode positions).
Split = Any
#: ``open(name, data_dir, config) -> EpisodeSource``
SourceOpener = Callable[[str, "str | os.PathLike[str]", Mapping[str, Any]], "EpisodeSource"]


@runtime_checkable
class EpisodeSource(Protocol):
    """One dataset in its storage format, as the pipeline reads it."""

    def select_split(self, train: bool, rank: int = 0, world_size: int = 1) -> Split:
        """``train`` / ``val`` episodes (the stored split, else the first 95 % / the rest), cut into ``world_size``
        disjoint contiguous parts of which ``rank`` gets its own."""
        ...

    def all_episodes(self) -> Split:
        """Every episode, every split (the statistics are computed over all of them)."""
        ...

    def num_episodes(self, split: Split) -> int:
        """Episodes in ``split``, without reading them."""
        ...

    def read_raw_trajectories(self, split: Split, *, shuffle: bool, seed: int, num_parallel_reads: int = 1,
                              decode_images: bool = True) -> Any:
        """A ``tf.data.Dataset`` of raw trajectories (:mod:`.schema`), frames encoded; a fixed ``seed`` gives a
        fixed order, and the thread count never changes it. ``decode_images=False`` may skip the frames' pixels
        (their bytes are then placeholders) when only actions and states are needed."""
        ...

    def fingerprint(self) -> dict[str, Any]:
        """What identifies the data on disk (JSON-able), for the statistics cache key: change the data, change it."""
        ...

    def stored_statistics(self, name: str, config: Mapping[str, Any],
                          transform: Optional[Callable[..., Any]]) -> Optional[dict[str, Any]]:
        """Statistics the dataset ships that its config asks to use (SPEC §3), or None to compute them."""
        ...

    def frame_sizes(self) -> dict[str, tuple[int, int]]:
        """``{observation key: (H, W)}`` of the stored camera frames whose size the format declares (the frames
        as recorded, before the pipeline resizes them); a key it does not declare is left out."""
        ...


_FORMATS: dict[str, str | SourceOpener] = {
    "rlds": "prismatic.vla.datasets.rlds.reader:open_source",
    "lerobot": "prismatic.vla.datasets.lerobot.reader:open_source",
}


def register_format(name: str, opener: SourceOpener | str) -> None:
    """Make ``"format": name`` in a dataset config open datasets with ``opener`` (or ``"module:function"``)."""
    _FORMATS[name.lower()] = opener


def format_name(config: Mapping[str, Any]) -> str:
    """The config's format (``rlds`` unless it says otherwise), checked against the known ones."""
    name = str(config.get("format", "rlds")).lower()
    if name not in _FORMATS:
        raise ValueError(f"unknown dataset format {name!r}; known formats: {sorted(_FORMATS)} "
                         "(add one with prismatic.vla.datasets.pipeline.formats.register_format)")
    return name


def open_source(name: str, data_dir: str | os.PathLike[str], config: Mapping[str, Any]) -> EpisodeSource:
    """Open dataset ``name`` (``name:1.2.0`` pins a version where the format has versions) in its config's format."""
    opener = _FORMATS[format_name(config)]
    if isinstance(opener, str):
        module, _, attr = opener.partition(":")
        opener = getattr(importlib.import_module(module), attr)
    return opener(name, data_dir, config)
