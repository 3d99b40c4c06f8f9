"""The ``fast`` head's tokenizer at start-up: BPE merges trained on the mixture's own normalized chunks.

pi0-FAST's universal merges live on a hub this project cannot assume; so the trainer fits a tokenizer on the
first ``--vla.fast_fit_chunks`` chunks of the training stream (the same normalization, chunk length and mixture
weights the model will train on), writes it into the run directory beside ``dataset_statistics.json``, and puts it
in the model's config, from where the export's ``config.json`` carries it to every consumer.

Rank 0 fits and saves; the other ranks read its files (:func:`~prismatic.training.distributed.main_first`), so
every rank tokenizes with the same merges. A resumed run reads the run directory's tokenizer; a run that starts
from a ``fast`` checkpoint with a tokenizer of the same chunk shape keeps that one (its ids mean something to the
model already).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np

from prismatic.training import distributed
from prismatic.vla.fast_tokenizer import CONFIG_FILE, FastActionIds, FastTokenizer

_log = logging.getLogger(__name__)


def fit_chunks(samples: Iterable[Mapping[str, Any]], chunk: int, count: int) -> list[np.ndarray]:
    """The normalized chunks ``[K, D]`` of the first ``count`` samples of a stream (each sample's current step and
    its ``K - 1`` future actions: the last ``K`` rows of its action window, as the batch transform reads them)."""
    out = []
    for sample in samples:
        action = np.asarray(sample["action"], dtype=np.float64)
        out.append((action if action.ndim == 2 else action[None])[-chunk:])
        if len(out) >= count:
            break
    if not out:
        raise ValueError("the training stream gave no samples to fit the FAST tokenizer on")
    return out


def prepare_fast_tokenizer(vla: Any, run_dir: Path, resume: bool, base_vocab_size: int,
                           starting: dict[str, Any] | None, stream: Callable[[], Iterable[Mapping[str, Any]]],
                           is_main: bool) -> FastActionIds:
    """This run's FAST tokenizer, identical on every rank (see the module docstring); ``stream`` makes the raw
    training stream (called on rank 0 only, and only when it fits)."""
    with distributed.main_first("the FAST tokenizer fit"):
        if is_main and not (resume and (run_dir / CONFIG_FILE).is_file()):
            tokenizer = _starting_tokenizer(starting, vla)
            if tokenizer is None:
                chunks = fit_chunks(stream(), vla.action_chunk, vla.fast_fit_chunks)
                tokenizer = FastTokenizer.train(chunks, vla.action_chunk, vla.action_dim, vla.fast_scale,
                                                vla.fast_vocab_size)
                _log.info("FAST tokenizer: %d ids (alphabet %d..%d) fitted on %d chunks of %d x %d",
                          tokenizer.vocab_size, tokenizer.config.min_value, tokenizer.config.max_value, len(chunks),
                          vla.action_chunk, vla.action_dim)
            tokenizer.save(run_dir)
        tokenizer = FastTokenizer.load(run_dir)
    ids = FastActionIds(tokenizer, base_vocab_size)
    shape = (vla.action_chunk, vla.action_dim)
    if ids.chunk_shape != shape:
        raise ValueError(f"{run_dir}'s FAST tokenizer encodes {ids.chunk_shape} chunks, the run {shape}; start a "
                         f"new --run_id for another action_chunk / action_dim")
    return ids


def _starting_tokenizer(starting: dict[str, Any] | None, vla: Any) -> FastTokenizer | None:
    """The starting checkpoint's tokenizer when it fits this run's chunks."""
    if not starting:
        return None
    tokenizer = FastTokenizer.from_dict(starting)
    if (tokenizer.config.chunk, tokenizer.config.action_dim) != (vla.action_chunk, vla.action_dim):
        _log.warning("the starting checkpoint's FAST tokenizer encodes %d x %d chunks, this run %d x %d: fitting a "
                     "new one", tokenizer.config.chunk, tokenizer.config.action_dim, vla.action_chunk, vla.action_dim)
        return None
    _log.info("FAST tokenizer: the starting checkpoint's (%d ids)", tokenizer.vocab_size)
    return tokenizer


def run_fast_tokenizer(run_dir: Path) -> dict[str, Any]:
    """The run's saved tokenizer as a config value (what its export writes into ``config.json``)."""
    return FastTokenizer.load(run_dir).to_dict()
