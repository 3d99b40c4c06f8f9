"""Cap glibc's malloc arenas, over which the RLDS data pipeline's threads spread its host memory.

glibc gives a thread that allocates while the existing arenas are busy an arena of its own (64 MiB heaps, up to
8 per core by default), and memory freed in one arena is not handed to another. tf.data runs about a hundred
threads in a training process, so decoded frames and shuffle-buffer entries freed by one thread pile up as free
space in many arenas: resident memory climbs, one half of the "memory leak" that users of the release's RLDS
loader hit (openvla/openvla#39, #167, #219; the other half, frames that kept their whole trajectory alive, is
fixed in ``traj_transforms.flatten_to_frames``). Two arenas keep the free space where the next allocation finds
it; on the quick start's data the pipeline alone grew 0.25 instead of 1.2 MB a batch and held 3.2 instead of
4.3 GB after 800 batches, at the same speed (docs/benchmarks.md, "Host memory of the data pipeline").

:func:`cap_malloc_arenas` is called by :mod:`prismatic.vla.datasets.pipeline.tf_setup` before TensorFlow is imported,
so every process that runs the pipeline gets the cap before its threads start. Setting ``MALLOC_ARENA_MAX`` in the
environment overrides it (glibc reads it at start-up; ``MALLOC_ARENA_MAX=0`` restores glibc's default).
"""

from __future__ import annotations

import ctypes
import os

#: glibc's ``mallopt`` parameter for the arena limit (``malloc.h``: ``M_ARENA_MAX``).
M_ARENA_MAX = -8
#: arenas a pipeline process keeps (measured on 2 cores; more cores may want more, via ``MALLOC_ARENA_MAX``)
DEFAULT_ARENAS = 2


def cap_malloc_arenas(arenas: int = DEFAULT_ARENAS) -> bool:
    """Limit this process to ``arenas`` malloc arenas, unless ``MALLOC_ARENA_MAX`` is set; returns whether it did.

    A no-op (False) where the C library has no ``mallopt`` (musl, macOS). glibc fixes its limit once a process
    holds more than 8 arenas, so this must run early: before a thread pool has allocated.
    """
    if "MALLOC_ARENA_MAX" in os.environ or arenas < 1:
        return False
    try:
        mallopt = getattr(ctypes.CDLL(None), "mallopt", None)
    except (OSError, TypeError):  # no C library to open by that name (Windows)
        mallopt = None
    if mallopt is None:
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(M_ARENA_MAX, int(arenas)))
