"""The data stream's position in a form that does not depend on the number of ranks, and how a resume on another
number of ranks re-deals the stream from it (no TensorFlow, no torch: plain numbers).

**The position** (:class:`DataPosition`, saved in every checkpoint's ``trainer_state.json``): how many samples of
each dataset the whole job has consumed, and the stream's *generation* (0 for the stream the run started with,
one more at every resume on another world size).

**A re-deal** (:class:`Redeal`, one per rank): when N' ranks resume from a position written by N != N' ranks, every
rank rebuilds its stream from the position, not from its (now meaningless) per-rank offset:

- *seeds*: every seed of the stream (file order, shuffles, augmentation) is derived from ``(seed, generation,
  samples consumed)``, so the re-dealt stream is deterministic given the checkpoint and the new world size;
- *epoch*: rank r' skips its share (``consumed[d] // N'``, the remainder to the first ranks) of each dataset's
  frame stream, so every dataset stands at the same epoch as the job did (which frames of the current epoch come
  again is left to the new order: exactly once per epoch holds again from the next epoch on);
- *mixture*: each dataset is shuffled on its own and the datasets are then interleaved by a deterministic rule
  (:func:`balanced_choices`) that first makes up the deficit the job had recorded against the mixture's weights
  (spread over the ranks; a dataset ahead by x samples waits about x / (its weight) draws), then keeps every rank
  ahead of each dataset's share by less than one sample and behind it by less than K - 1 for K datasets (below 1.7
  measured with up to 30). So once the recorded deficit is made up, the job's count of every dataset is within
  N' x max(1, K - 1) samples of its weight x all samples the job consumed: within one global batch whenever
  per-device batch x accumulation >= K - 1.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["DataPosition", "Redeal", "balanced_choices", "plan_redeal"]


@dataclasses.dataclass(frozen=True)
class DataPosition:
    """Samples of each dataset the whole job consumed (summed over ranks), and the stream's generation."""

    consumed: dict[str, int]
    generation: int = 0

    @property
    def samples(self) -> int:
        return sum(self.consumed.values())

    def to_json(self) -> dict[str, Any]:
        return {"generation": self.generation, "consumed": dict(self.consumed), "samples": self.samples}

    @classmethod
    def from_json(cls, state: Mapping[str, Any]) -> DataPosition:
        return cls({str(k): int(v) for k, v in state["consumed"].items()}, int(state["generation"]))


@dataclasses.dataclass(frozen=True)
class Redeal:
    """How one rank's stream restarts from a :class:`DataPosition` (see the module docstring).

    ``origin``: the job's consumption when the stream was re-dealt (this rank's later counts add to it);
    ``skips`` / ``credits``: per dataset, in the mixture's order, the frames this rank skips and the samples it
    owes (positive) or is ahead by (negative) against the mixture's weights.
    """

    generation: int
    seed_key: int
    origin: dict[str, int]
    skips: list[int]
    credits: list[float]

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, state: Mapping[str, Any]) -> Redeal:
        return cls(int(state["generation"]), int(state["seed_key"]), {str(k): int(v) for k, v in state["origin"].items()},
                   [int(s) for s in state["skips"]], [float(c) for c in state["credits"]])


def plan_redeal(position: DataPosition, weights: Mapping[str, float], rank: int, world_size: int) -> Redeal:
    """Rank ``rank`` of ``world_size``'s re-dealt stream from ``position``; ``weights`` (name -> sampling probability,
    in the mixture's order) are the mixture's. Every rank computes its part from the same numbers."""
    if not 0 <= rank < world_size:
        raise ValueError(f"rank must lie in [0, world_size={world_size}), got {rank}")
    unknown = set(position.consumed) - set(weights)
    if unknown:
        raise ValueError(f"the checkpoint's data position names datasets the mixture lacks: {sorted(unknown)}")
    names = list(weights)
    consumed = [int(position.consumed.get(n, 0)) for n in names]
    total = sum(consumed)
    skips = [c // world_size + (1 if rank < c % world_size else 0) for c in consumed]
    credits = [(float(weights[n]) * total - c) / world_size for n, c in zip(names, consumed)]
    return Redeal(generation=position.generation + 1, seed_key=total, origin=dict(zip(names, consumed)), skips=skips,
                  credits=credits)


def balanced_choices(probs: Sequence[float], credits: Sequence[float] | None = None) -> Iterator[int]:
    """Dataset indices, forever: each draw takes the dataset furthest behind its share (``probs``, plus the initial
    ``credits`` owed). After ``n`` draws dataset ``d`` has been drawn ``probs[d] * n + credits[d] - e[d]`` times,
    with ``-1 < e[d] < K - 1`` for ``K`` datasets once the credits are paid (e > -1 holds since a drawn dataset led
    with e + p >= 1 / K, and the e sum to 0); this is the numpy reference of the pipeline's TF version."""
    p = np.asarray(probs, dtype=np.float64)
    e = np.zeros_like(p) if credits is None else np.asarray(credits, dtype=np.float64).copy()
    while True:
        e += p
        d = int(np.argmax(e))
        e[d] -= 1.0
        yield d
