"""Which episodes of a LeRobot dataset a rank reads, and in what order (the RLDS reader's rules; see
:mod:`prismatic.vla.datasets.lerobot.reader`): the ``train`` / ``val`` split, disjoint contiguous parts per rank,
and data files shuffled by the seed with episodes of up to 16 files interleaved 16 at a time (tfds's file
interleave)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np

from prismatic.vla.datasets.lerobot.meta import LeRobotFormatError

if TYPE_CHECKING:
    from prismatic.vla.datasets.lerobot.reader import LeRobotSource

__all__ = ["FILE_BLOCK_LENGTH", "FILE_CYCLE_LENGTH", "episode_order", "select_split"]

FILE_CYCLE_LENGTH = 16
FILE_BLOCK_LENGTH = 16


def _parse_range(text: str, n: int, where: str) -> tuple[int, int]:
    try:
        a, b = (int(x) for x in str(text).split(":"))
    except ValueError:
        raise LeRobotFormatError(f"{where}: split {text!r} is not 'start:stop'") from None
    return max(0, a), min(n, b)


def select_split(source: LeRobotSource, train: bool, rank: int = 0, world_size: int = 1) -> list[int]:
    """Positions (into ``source.meta.episodes``) of this split and rank."""
    n = len(source.meta.episodes)
    splits = source.meta.info.get("splits") or {}
    where = f"{source.root / 'meta/info.json'}"
    if "val" in splits and "train" in splits:
        lo, hi = _parse_range(splits["train" if train else "val"], n, where)
        base = "train" if train else "val"
    else:
        cut = int(round(95 * n / 100.0))
        lo, hi = (0, cut) if train else (cut, n)
        base = "train[:95%]" if train else "train[95%:]"
    if not 0 <= rank < world_size:
        raise ValueError(f"rank must lie in [0, world_size={world_size}), got {rank}")
    count = hi - lo
    per, extra = divmod(count, world_size)
    start = lo + per * rank + min(rank, extra)
    stop = lo + per * (rank + 1) + min(rank + 1, extra)
    if stop <= start:
        raise ValueError(
            f"dataset {source.name!r}: split {base!r} has {count} episodes, which leaves none for rank {rank} of "
            f"{world_size}" if world_size > 1 else f"dataset {source.name!r}: split {base!r} holds no episodes"
        )
    return list(range(start, stop))


def episode_order(source: LeRobotSource, positions: Sequence[int], shuffle: bool, seed: int) -> list[int]:
    """The read order of ``positions``: data files shuffled by ``seed`` (when ``shuffle``), episodes of up to 16
    files interleaved 16 at a time (tfds's file interleave), each file's episodes in order."""
    by_file: dict[str, list[int]] = {}
    for p in positions:
        by_file.setdefault(source.meta.episodes[p].data_file, []).append(p)
    files = list(by_file)
    if shuffle and len(files) > 1:
        files = [files[i] for i in np.random.default_rng(int(seed)).permutation(len(files))]
    queues = [list(by_file[f]) for f in files]
    order: list[int] = []
    active, pending = queues[:FILE_CYCLE_LENGTH], queues[FILE_CYCLE_LENGTH:]
    while active:
        nxt = []
        for q in active:
            order.extend(q[:FILE_BLOCK_LENGTH])
            del q[:FILE_BLOCK_LENGTH]
            if q:
                nxt.append(q)
            elif pending:
                nxt.append(pending.pop(0))
        active = nxt
    return order
