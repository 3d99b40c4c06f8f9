"""Import TensorFlow for the data pipeline, hidden from every GPU.

TensorFlow only reads and transforms data here; if it saw the GPUs it would reserve most of their memory at the
first op and starve PyTorch. Every tf-side module of the pipeline imports ``tf`` from here, so the devices are
hidden before any op runs. Importing this module is the only way the pipeline pulls in TensorFlow.
"""

from __future__ import annotations

import logging
import os
from typing import Any, Callable

from prismatic.util.malloc import cap_malloc_arenas

# Quiet start-up, before TensorFlow is imported (both are read when its libraries load); set either to override.
# TF_CPP_MIN_LOG_LEVEL=1 drops TensorFlow's C++ INFO lines; warnings and errors stay. Since TensorFlow logs through
# absl, its oneDNN notice ("I0000 ... port.cc] oneDNN custom operations are on ...", after "WARNING: All log
# messages before absl::InitializeLog() ...", twice per process) ignores that level; TF_ENABLE_ONEDNN_OPTS=0 turns
# off the oneDNN kernels that notice is about (and the "oneDNN supports DT_UINT8 only on platforms with AVX-512"
# error line of the first image op): they speed up matmuls and convolutions, which a data pipeline hardly runs.
# Processes started after this import inherit both.
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "1")
os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")
# Two malloc arenas instead of glibc's one per busy thread, before TensorFlow starts its thread pools: the process
# then holds 1-1.5 GB less on the quick start's data (prismatic/util/malloc.py; MALLOC_ARENA_MAX overrides).
cap_malloc_arenas()

import tensorflow as tf  # noqa: E402

_log = logging.getLogger(__name__)


def hide_gpus_from_tensorflow() -> None:
    """Make TensorFlow CPU-only for this process (idempotent)."""
    try:
        tf.config.set_visible_devices([], "GPU")
    except RuntimeError:  # devices were already initialized by an earlier TensorFlow op
        if tf.config.get_visible_devices("GPU"):
            _log.warning("TensorFlow initialized the GPUs before the data pipeline could hide them")


hide_gpus_from_tensorflow()


def graph_fn(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Mark a tf.data map / filter function as plain graph code: no AutoGraph conversion.

    AutoGraph would rewrite every function (and every transform it calls) through its AST transpiler, which costs
    seconds per dataset when a pipeline is built. Pipeline code uses ``tf.cond`` / ``tf.where`` for data-dependent
    control flow, so it needs none; Python ``if`` on static properties (shapes, dict keys) works as usual.
    """
    return tf.autograph.experimental.do_not_convert(fn)


__all__ = ["tf", "hide_gpus_from_tensorflow", "graph_fn"]
