"""One optimizer step of the tiny VLA on 8 fixed samples, split over this process group's ranks and
``accumulation`` micro-batches; rank 0 writes the loss and the full weights after the step to ``out``.

Run in-process by tests/training/test_accumulation.py (a world of one) and under
``torchrun --nproc_per_node 2`` (``python accumulation_worker.py OUT ACCUMULATION [STAGE]``).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import torch
from torch.distributed.checkpoint.state_dict import StateDictOptions, get_model_state_dict

from prismatic.conf.vla import VLAConfig
from prismatic.training import distributed
from prismatic.training.fsdp import FSDPStrategy
from prismatic.training.metrics import ActionMetrics
from prismatic.training.model_init import build_sharded_model
from prismatic.training.optim import build_optimizer
from prismatic.training.train import optimizer_step
from prismatic.vla.datasets import PaddedCollatorForActionPrediction, RLDSBatchTransform

N_SAMPLES = 8
WORDS = ["move", "the", "red", "square", "to", "top", "left", "corner", "slowly", "please"]


def samples(action_tokenizer, processor) -> list[dict]:
    rng = np.random.default_rng(0)
    transform = RLDSBatchTransform(action_tokenizer, processor.tokenizer, processor.image_processor.transform)
    out = []
    for i in range(N_SAMPLES):
        words = " ".join(WORDS[: 3 + i % 5])  # prompts of different lengths: padding differs per split
        sample = {"observation": {"image_primary": rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)},
                  "action": rng.uniform(-1, 1, 7).astype(np.float32), "language_instruction": words,
                  "dataset_name": ["ds_a", "ds_b"][i % 2]}
        out.append(transform(sample))
    return out


def train_on_samples(steps: int, mixed_precision: bool = False, fsdp: bool = False
                     ) -> tuple[list[float], torch.nn.Module]:
    """``steps`` optimizer steps of the tiny VLA in this process on the fixed samples (two micro-batches a step, as
    with accumulation 2), under the strategy's ``mixed_precision`` and FSDP2-at-world-size-1 settings; the loss of
    every step and the model."""
    ctx = distributed.init_distributed()
    torch.manual_seed(0)
    vla = VLAConfig.named("tiny+mx-tiny-bridge")
    strategy = FSDPStrategy(vla.train_strategy, mixed_precision, True, False, fsdp_at_world_size_1=fsdp)
    model, processor, _ = build_sharded_model(vla, None, None, lambda m: strategy.shard(m, ctx.device, 1), ctx.device,
                                              True)
    collate = PaddedCollatorForActionPrediction(processor.tokenizer.model_max_length, processor.tokenizer.pad_token_id)
    batch = collate(samples(model.action_tokenizer, processor))
    metrics = ActionMetrics(["ds_a", "ds_b"], model.action_tokenizer, ctx.device)
    batch["dataset_ids"] = metrics.dataset_ids(batch["dataset_names"])
    model.train()
    optimizer = build_optimizer(model, 1e-3, 0.0)
    losses = []
    for _ in range(steps):
        optimizer_step(model, optimizer, [batch, batch], metrics, strategy, ctx.device, 1.0, 1)
        losses.append(metrics.reduce()["loss"])
    return losses, model


def run(out: Path, accumulation: int, stage: str = "full") -> None:
    ctx = distributed.init_distributed()
    torch.manual_seed(0)
    vla = dataclasses.replace(VLAConfig.named("tiny+mx-tiny-bridge"), stage=stage)
    strategy = FSDPStrategy(vla.train_strategy, False, True, False)
    model, processor, _ = build_sharded_model(vla, None, None, lambda m: strategy.shard(m, ctx.device, ctx.world_size),
                                              ctx.device, ctx.is_main)
    base = model.get_base_model() if hasattr(model, "get_base_model") else model
    mine = samples(base.action_tokenizer, processor)
    per_rank = N_SAMPLES // ctx.world_size
    mine = mine[ctx.rank * per_rank:(ctx.rank + 1) * per_rank]
    collate = PaddedCollatorForActionPrediction(processor.tokenizer.model_max_length, processor.tokenizer.pad_token_id)
    metrics = ActionMetrics(["ds_a", "ds_b"], base.action_tokenizer, ctx.device)
    size = per_rank // accumulation
    micro = [collate(mine[i:i + size]) for i in range(0, per_rank, size)]
    for batch in micro:
        batch["dataset_ids"] = metrics.dataset_ids(batch["dataset_names"])
    optimizer = build_optimizer(model, 1e-3, 0.0)
    optimizer_step(model, optimizer, micro, metrics, strategy, ctx.device, 1.0, ctx.world_size)
    row = metrics.reduce()
    weights = get_model_state_dict(model, options=StateDictOptions(full_state_dict=True, cpu_offload=True))
    if ctx.is_main:
        torch.save({"metrics": row, "weights": {k: v.float() for k, v in weights.items()}}, out)
    distributed.barrier()


if __name__ == "__main__":
    run(Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3] if len(sys.argv) > 3 else "full")
    distributed.shutdown()
