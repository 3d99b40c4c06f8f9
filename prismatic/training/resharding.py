"""Resuming a run on another number of ranks (a preempted job comes back on whatever the cluster gives it).

What a resume from a checkpoint written by N ranks guarantees on N' ranks:

- **N' = N**: exactly the uninterrupted run, bit for bit, as before (each rank reloads its own data-stream offset
  and RNG).
- **N' != N**: the model, optimizer, weights' average, schedule and step load resharded by
  ``torch.distributed.checkpoint`` (each rank reads only the slices of its own new shards). The global batch and
  the schedule are kept: the per-device batch stays and the accumulation becomes ``global / (per-device x N')``;
  when no accumulation fits, the run stops before any step and names the ``--vla.per_device_batch_size`` (and the
  accumulation it gives) to pass. The data stream restarts on every rank from the job's rank-independent position
  (samples of each dataset consumed, and the stream's generation), reseeded from it deterministically, every
  dataset at the epoch the job had reached, and the mixture kept: once the deficit recorded against the mixture's
  weights is made up, no dataset is over-sampled by N' samples or more, nor under-sampled by more than
  N' x (datasets - 1) (1.7 N' measured with up to 30 datasets): within one global batch whenever the per-device
  batch x accumulation is at least the number of datasets - 1
  (:mod:`prismatic.vla.datasets.stream_position`). The Python / NumPy / torch RNG of every rank is reseeded from
  the same numbers. The losses go on within the noise of a run that saw the data in another order, which is what
  the new stream is; they are not the uninterrupted run's.

Each resume (step, world size before and after) is logged and appended to ``run_config.json``'s ``history``.
"""

from __future__ import annotations

import json
import logging
import random
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np
import torch
import torch.distributed as dist

from prismatic.training.checkpointing import CheckpointManager
from prismatic.util.jsonable import write_json_atomic
from prismatic.vla.datasets.stream_position import DataPosition

if TYPE_CHECKING:
    from prismatic.vla.datasets import RLDSDataset

_log = logging.getLogger(__name__)

DATA_POSITION = "data_position"
HISTORY = "history"


def batch_split(global_batch: int, per_device: int, world_size: int) -> int:
    """The accumulation that keeps ``global_batch`` with ``per_device`` samples on ``world_size`` ranks, or a
    ``ValueError`` naming the per-device batch and accumulation to pass instead."""
    per_step = per_device * world_size
    if global_batch % per_step == 0:
        return global_batch // per_step
    fits = [b for b in range(per_device, 0, -1) if global_batch % (b * world_size) == 0]
    if fits:
        hint = (f"pass --vla.per_device_batch_size {fits[0]} (accumulation {global_batch // (fits[0] * world_size)} "
                f"follows)")
    else:
        ranks = [w for w in range(1, global_batch + 1) if global_batch % w == 0]
        hint = (f"no per-device batch does, since {global_batch} is not a multiple of {world_size}: run on a number "
                f"of ranks that divides it ({', '.join(map(str, ranks[:12]))}{', ...' if len(ranks) > 12 else ''})")
    raise ValueError(f"global_batch_size={global_batch} is not divisible by per_device_batch_size={per_device} x "
                     f"world_size={world_size}; to keep the global batch (and the schedule) {hint}")


def check_resumable(checkpoint: Path, world_size: int) -> dict[str, Any]:
    """The checkpoint's shared state, refused before any model or data work when it cannot resume on
    ``world_size`` ranks (written on another number before data positions were recorded)."""
    state = CheckpointManager.read_trainer_state(checkpoint)
    if state["world_size"] != world_size and DATA_POSITION not in state:
        raise ValueError(
            f"checkpoint {checkpoint} was written by {state['world_size']} ranks before this trainer recorded "
            f"rank-independent data positions, and this run has {world_size}: resume it on {state['world_size']} "
            f"ranks once (its next checkpoint then resumes on any number), or export it (scripts/export_hf.py) and "
            f"start a new run from it with --pretrained_checkpoint")
    return state


def global_data_position(dataset: RLDSDataset, device: torch.device) -> DataPosition:
    """The job's data position: every rank's per-dataset counts summed (collective), added to the stream's origin."""
    names = list(dataset.sample_weights)
    mine = dataset.consumed()
    counts = torch.tensor([mine.get(n, 0) for n in names], dtype=torch.int64, device=device)
    if dist.is_initialized() and dist.get_world_size() > 1:
        dist.all_reduce(counts)
    origin = dataset.origin()
    return DataPosition({n: origin.consumed.get(n, 0) + int(c) for n, c in zip(names, counts.tolist())},
                        origin.generation)


def reseed(seed: int, position: DataPosition, rank: int) -> None:
    """Python, NumPy and torch RNG (every device's) of ``rank``, from the seed and the recorded position."""
    parts = [int(p) & 0xFFFFFFFF for p in (seed, position.generation, position.samples, rank)]
    value = int(np.random.SeedSequence(parts).generate_state(1)[0] & 0x7FFFFFFF)
    random.seed(value)
    np.random.seed(value)
    torch.manual_seed(value)


def restore_data_stream(dataset: RLDSDataset, trainer_state: Mapping[str, Any], rank_state: Mapping[str, Any] | None,
                        seed: int, rank: int) -> None:
    """Same world size: this rank's saved offset (``rank_state``). Another (``rank_state`` None): the stream
    re-dealt from the job's position and the RNG reseeded from it."""
    if rank_state is not None:
        dataset.load_state_dict(rank_state["data"])
        return
    position = DataPosition.from_json(trainer_state[DATA_POSITION])
    dataset.redeal(position)
    reseed(seed, position, rank)


def record_resume(run_dir: Path, history: list[dict[str, Any]], step: int, before: int, after: int,
                  accumulation: int) -> None:
    """Log a resume and append it to the ``history`` of ``run_config.json`` (main rank, after the config is
    written; ``history`` is the list read before it was)."""
    entry = {"event": "resume", "step": step, "world_size_before": before, "world_size_after": after,
             "accumulation": accumulation, "time": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    _log.info("resumed at step %d on %d ranks (checkpoint written by %d)%s", step, after, before,
              "" if before == after else "; the data stream was re-dealt from the job's position")
    path = run_dir / "run_config.json"
    write_json_atomic(path, {**json.loads(path.read_text()), HISTORY: [*history, entry]})


def read_history(run_dir: Path) -> list[dict[str, Any]]:
    """The resumes recorded so far in ``run_config.json`` (none for a new run)."""
    path = run_dir / "run_config.json"
    return list(json.loads(path.read_text()).get(HISTORY, [])) if path.is_file() else []
