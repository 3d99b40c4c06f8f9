"""Process-group setup from torchrun's environment; a plain ``python`` process is a world of one."""

from __future__ import annotations

import os
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import timedelta
from typing import Iterator

import torch
import torch.distributed as dist

from prismatic.util.cuda_setup import configure_cuda


@dataclass(frozen=True)
class DistributedContext:
    rank: int
    local_rank: int
    world_size: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed(timeout_s: float = 1800.0) -> DistributedContext:
    """Join (or create) the default process group: nccl on CUDA, gloo on the CPU.

    Reads ``RANK`` / ``LOCAL_RANK`` / ``WORLD_SIZE`` / ``MASTER_ADDR`` / ``MASTER_PORT`` as torchrun sets them, so
    the same call works on one CPU, one GPU or many nodes. Without torchrun it starts a single-process group on a
    local file store, so FSDP runs the same code path with a world of one. On CUDA the group is bound to this
    rank's GPU (``device_id``: NCCL connects at once, and a barrier knows its device) and TF32 and expandable
    allocator segments are on (:mod:`prismatic.util.cuda_setup`).
    """
    rank = int(os.environ.get("RANK", 0))
    local_rank = int(os.environ.get("LOCAL_RANK", 0))
    world_size = int(os.environ.get("WORLD_SIZE", 1))
    if torch.cuda.is_available():
        torch.cuda.set_device(local_rank)
        device, backend = torch.device("cuda", local_rank), "nccl"
        configure_cuda()
    else:
        device, backend = torch.device("cpu"), "gloo"
    if not dist.is_initialized():
        bind = {"device_id": device} if device.type == "cuda" else {}
        if "MASTER_ADDR" in os.environ:
            dist.init_process_group(backend, rank=rank, world_size=world_size, timeout=timedelta(seconds=timeout_s),
                                    **bind)
        else:
            store = dist.HashStore()
            dist.init_process_group(backend, store=store, rank=0, world_size=1, timeout=timedelta(seconds=timeout_s),
                                    **bind)
    return DistributedContext(rank=rank, local_rank=local_rank, world_size=world_size, device=device)


def barrier() -> None:
    if dist.is_initialized():
        dist.barrier()


#: How long the other ranks wait for rank 0's start-up work (dataset statistics of a large mixture: hours)
STARTUP_TIMEOUT_S = 24 * 3600.0


@contextmanager
def main_first(what: str, timeout_s: float = STARTUP_TIMEOUT_S) -> Iterator[None]:
    """Rank 0 runs the block first, then the other ranks run it (e.g. rank 0 computes and caches statistics, the
    others read its cache); every rank enters it.

    The ranks wait on a gloo group of their own, created here by all of them together, with a long timeout: the
    default group's barrier would be an NCCL collective under its 30-minute watchdog, which kills the job while
    rank 0 is still computing. A timeout names what the ranks were waiting for.
    """
    if not dist.is_initialized() or dist.get_world_size() == 1:
        yield
        return
    group = dist.new_group(backend="gloo", timeout=timedelta(seconds=timeout_s))

    def wait() -> None:
        try:
            dist.monitored_barrier(group=group, timeout=timedelta(seconds=timeout_s), wait_all_ranks=True)
        except RuntimeError as exc:
            raise RuntimeError(f"rank {dist.get_rank()}: no rank 0 after {timeout_s:.0f} s ({what}): {exc}") from exc

    try:
        if dist.get_rank() == 0:
            yield
            wait()
        else:
            wait()
            yield
    finally:
        dist.destroy_process_group(group)


def shutdown() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()
