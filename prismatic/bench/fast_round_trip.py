"""How well FAST tokens keep a dataset's action chunks, at several DCT scales (``scripts/bench_fast.py``).

The chunks are the ones the ``fast`` head trains on: every step with its ``K - 1`` following actions (the episode's
last action repeated past its end, as the pipeline pads), normalized with ``BOUNDS_Q99`` statistics of the fitting
episodes (SPEC §3). Every fifth episode is held out: the tokenizer is fitted on the others and measured on those,
so the table shows what a new episode's chunk costs, not a memorized one. The 256 bins' error on the same chunks is
the row to beat (their rounding: at most half a bin, 1/255).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from prismatic.vla.action_tokenizer import ActionTokenizer
from prismatic.vla.fast_tokenizer import FastTokenizer, round_trip_error
from prismatic.vla.normalization import normalize


@dataclass(frozen=True)
class RoundTripRow:
    scale: float
    ids_in_use: int
    mean_abs_error: float
    max_abs_error: float
    ids_per_chunk: float
    incomplete: int
    #: why the scale has no tokenizer (its coefficients need more characters than the vocabulary holds), else ""
    skipped: str = ""


def episode_actions(data_dir: str | Path, name: str) -> list[np.ndarray]:
    """Each episode's raw actions ``[T, D]`` of the RLDS dataset ``data_dir/name`` (train split, in order)."""
    from prismatic.vla.datasets.pipeline.tf_setup import hide_gpus_from_tensorflow
    from prismatic.vla.datasets.rlds.reader import load_builder

    hide_gpus_from_tensorflow()
    builder = load_builder(name, data_dir)
    episodes = []
    for episode in builder.as_dataset(split="train"):  # a dataset of episodes, each a dataset of steps
        steps = episode["steps"].map(lambda step: step["action"])
        episodes.append(np.stack(list(steps.as_numpy_iterator())).astype(np.float64))
    if not episodes:
        raise ValueError(f"{data_dir}/{name} has no episodes in its train split")
    return episodes


def q99_statistics(episodes: Sequence[np.ndarray]) -> dict[str, list]:
    """SPEC §3's action statistics of ``episodes`` (the gripper, the last dimension, unnormalized)."""
    actions = np.concatenate(list(episodes))
    dim = actions.shape[1]
    return {"q01": np.quantile(actions, 0.01, axis=0).tolist(), "q99": np.quantile(actions, 0.99, axis=0).tolist(),
            "min": actions.min(0).tolist(), "max": actions.max(0).tolist(), "mask": [True] * (dim - 1) + [False]}


def chunks_of(episode: np.ndarray, chunk: int) -> list[np.ndarray]:
    """Step t's chunk: actions t .. t + K - 1, the last repeated past the episode's end."""
    padded = np.concatenate([episode, np.repeat(episode[-1:], chunk - 1, axis=0)])
    return [padded[t:t + chunk] for t in range(len(episode))]


def round_trip_table(episodes: Sequence[np.ndarray], chunk: int, scales: Iterable[float], vocab_size: int = 1024,
                     held_out_every: int = 5) -> tuple[list[RoundTripRow], dict[str, float]]:
    """One row per scale on the held-out episodes' chunks, and the 256 bins' error on the same chunks."""
    fit_eps = [e for i, e in enumerate(episodes) if i % held_out_every]
    test_eps = [e for i, e in enumerate(episodes) if not i % held_out_every]
    if not fit_eps or not test_eps:
        raise ValueError(f"{len(episodes)} episodes: need at least {held_out_every} to hold one out")
    stats = q99_statistics(fit_eps)
    fit = [c for e in fit_eps for c in chunks_of(normalize(e, stats), chunk)]
    test = [c for e in test_eps for c in chunks_of(normalize(e, stats), chunk)]
    rows = []
    for scale in scales:
        try:
            tokenizer = FastTokenizer.train(fit, chunk, fit[0].shape[1], scale=scale, vocab_size=vocab_size)
        except ValueError as exc:  # the alphabet alone exceeds the vocabulary: a row that says so
            rows.append(RoundTripRow(scale, 0, float("nan"), float("nan"), float("nan"), 0, str(exc)))
            continue
        errors = round_trip_error(tokenizer, test)
        incomplete = sum(not tokenizer.decode(tokenizer.encode(c))[1] for c in test)
        rows.append(RoundTripRow(scale, tokenizer.vocab_size, errors["mean_abs_error"], errors["max_abs_error"],
                                 errors["ids_per_chunk"], incomplete))
    bins = ActionTokenizer(32000)
    stacked = np.stack(test)
    err = np.abs(bins.decode(bins.encode(stacked)) - np.clip(stacked, -1, 1))
    return rows, {"mean_abs_error": float(err.mean()), "max_abs_error": float(err.max()),
                  "ids_per_chunk": float(stacked[0].size), "fit_chunks": len(fit), "test_chunks": len(test)}


def markdown(rows: Sequence[RoundTripRow], bins: dict[str, float], chunk: int, dim: int) -> str:
    lines = [f"FAST round trip on {bins['test_chunks']} held-out chunks of {chunk} x {dim} (fitted on "
             f"{bins['fit_chunks']}); errors in normalized units ([-1, 1])", "",
             "| tokens | scale | ids in use | mean abs error | max abs error | ids per chunk | compression | "
             "incomplete |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        if r.skipped:
            lines.append(f"| FAST | {r.scale:g} | - | - | - | - | - | {r.skipped} |")
            continue
        lines.append(f"| FAST | {r.scale:g} | {r.ids_in_use} | {r.mean_abs_error:.4f} | {r.max_abs_error:.4f} | "
                     f"{r.ids_per_chunk:.1f} | {chunk * dim / r.ids_per_chunk:.1f}x | {r.incomplete} |")
    lines.append(f"| 256 bins | - | 256 | {bins['mean_abs_error']:.4f} | {bins['max_abs_error']:.4f} | "
                 f"{bins['ids_per_chunk']:.0f} | 1.0x | 0 |")
    return "\n".join(lines)
