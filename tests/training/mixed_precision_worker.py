"""One optimizer step of the tiny VLA with the l1 head and a state input under FSDP2's bf16 mixed precision;
rank 0 writes (JSON, to ``out``) the dtypes of the float arguments the model's forward received, whether the
``actions`` targets arrived bit-equal to the batch's, and the loss.

Run under ``torchrun --nproc_per_node 2`` by tests/training/test_fsdp.py (``python mixed_precision_worker.py OUT``).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from prismatic.conf.vla import VLAConfig
from prismatic.training import distributed
from prismatic.training.fsdp import FSDPStrategy
from prismatic.training.metrics import ActionMetrics
from prismatic.training.model_init import build_sharded_model
from prismatic.training.optim import build_optimizer
from prismatic.training.train import optimizer_step
from prismatic.vla.datasets import PaddedCollatorForActionPrediction, RLDSBatchTransform

CHUNK, PROPRIO = 2, 5
#: samples per rank: (19 + 18) x 14 targets / 2 ranks = 259 supervised targets per rank, which bf16 rounds to 260
SAMPLES = (19, 18)


def run(out: Path) -> None:
    ctx = distributed.init_distributed()
    torch.manual_seed(0)
    vla = dataclasses.replace(VLAConfig.named("tiny+mx-tiny-bridge"), action_head="l1", action_chunk=CHUNK,
                              proprio_dim=PROPRIO, enable_mixed_precision_training=True)
    strategy = FSDPStrategy(vla.train_strategy, True, True, False)
    model, processor, _ = build_sharded_model(vla, None, None, lambda m: strategy.shard(m, ctx.device, ctx.world_size),
                                              ctx.device, ctx.is_main)
    seen: dict[str, Any] = {}

    def record(module: torch.nn.Module, args: tuple, kwargs: dict) -> None:  # runs after FSDP's own pre-hook
        seen.update({k: v.clone() for k, v in kwargs.items() if isinstance(v, torch.Tensor) and v.is_floating_point()})

    model.register_forward_pre_hook(record, with_kwargs=True)
    rng = np.random.default_rng(ctx.rank)
    transform = RLDSBatchTransform(model.action_tokenizer, processor.tokenizer, processor.image_processor.transform,
                                   placeholder_id=processor.tokenizer.pad_token_id, use_proprio=True)
    # targets and states that bf16 cannot hold (8 mantissa bits): any rounding shows
    samples = [transform({"observation": {"image_primary": rng.integers(0, 255, (64, 64, 3), dtype=np.uint8),
                                          "proprio": rng.uniform(-1, 1, PROPRIO).astype(np.float32)},
                          "action": rng.uniform(-1, 1, (CHUNK, 7)).astype(np.float32),
                          "language_instruction": "move the red square", "dataset_name": "ds_a"})
               for _ in range(SAMPLES[ctx.rank])]
    batch = PaddedCollatorForActionPrediction(processor.tokenizer.model_max_length,
                                              processor.tokenizer.pad_token_id)(samples)
    metrics = ActionMetrics(["ds_a"], model.action_tokenizer, ctx.device, CHUNK)
    batch["dataset_ids"] = metrics.dataset_ids(batch["dataset_names"])
    model.train()
    optimizer_step(model, build_optimizer(model, 1e-3, 0.0), [batch], metrics, strategy, ctx.device, 1.0,
                   ctx.world_size)
    row = metrics.reduce()
    if ctx.is_main:
        out.write_text(json.dumps({
            "dtypes": {k: str(v.dtype) for k, v in seen.items()},
            "actions_exact": bool(torch.equal(seen["actions"], batch["actions"])),
            "proprio_exact": bool(torch.equal(seen["proprio"], batch["proprio"])),
            "num_items": float(seen["num_items_in_batch"]), "loss": row["loss"]}))
    distributed.barrier()


if __name__ == "__main__":
    run(Path(sys.argv[1]))
    distributed.shutdown()
