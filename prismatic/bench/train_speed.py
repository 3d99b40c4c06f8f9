"""The quick start's training step under the trainer's old and new CPU settings, side by side (``scripts/bench_train.py
--quickstart``).

Every variant runs the trainer's own step (:func:`prismatic.training.train.optimizer_step`: the model from
``build_sharded_model`` wrapped by the :class:`~prismatic.training.fsdp.FSDPStrategy`, fused AdamW, clipping) on
the quick start's recipe (``tiny+mx-metaworld-tokens-parallel-k8-wrist``: the tiny fused model, two cameras, 8-step
chunks of 4-D actions, batch 32), from the same initial weights, on the same batches made by the trainer's
``RLDSBatchTransform`` and collator from random frames, each in its own process (the torch thread count is per
process). It reports steps/s, samples/s and the model FLOPs utilization: the step's FLOPs (counted by
``torch.utils.flop_counter`` over one forward + backward) / the step time / this CPU's measured matmul rate at the
step's precision and thread count. The loss of every variant at the same steps shows that a faster setting trains
the same.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
from typing import Any

RECIPE = "tiny+mx-metaworld-tokens-parallel-k8-wrist"
ACTION_DIM = 4  # Meta-World: xyz + gripper

#: (name, FSDP2 in a world of one, torch threads as a share of the cores, bf16 autocast, its attention in fp32)
VARIANTS = [
    {"name": "before: FSDP2 at world size 1, half the cores", "fsdp": True, "threads": "half", "bf16": False},
    {"name": "FSDP2, all cores", "fsdp": True, "threads": "all", "bf16": False},
    {"name": "plain module, half the cores", "fsdp": False, "threads": "half", "bf16": False},
    {"name": "plain module, all cores (fp32)", "fsdp": False, "threads": "all", "bf16": False},
    {"name": "plain module, all cores, bf16 autocast, bf16 attention", "fsdp": False, "threads": "all", "bf16": True,
     "attention_fp32": False},
    {"name": "plain module, all cores, bf16 autocast, fp32 attention", "fsdp": False, "threads": "all", "bf16": True,
     "attention_fp32": True},
]


def cpu_cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def threads_for(share: str, cores: int) -> int:
    return max(1, cores // 2) if share == "half" else cores


def matmul_flops_per_s(dtype: Any, n: int = 1024, repeats: int = 8) -> float:
    """This CPU's dense matmul rate at ``dtype`` with the current torch threads (best of ``repeats``)."""
    import torch

    a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
    torch.mm(a, b)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        torch.mm(a, b)
        best = min(best, time.perf_counter() - t0)
    return 2 * n**3 / best


def quickstart_batches(action_tokenizer: Any, processor: Any, placeholder: int, count: int, batch_size: int,
                       seed: int = 0) -> list[dict[str, Any]]:
    """``count`` collated batches of the quick start's shape, from random frames through the trainer's transform."""
    import numpy as np

    from prismatic.vla.datasets import PaddedCollatorForActionPrediction, RLDSBatchTransform

    rng = np.random.default_rng(seed)
    transform = RLDSBatchTransform(action_tokenizer, processor.tokenizer, processor.image_processor.transform,
                                   image_keys=["image_primary", "image_wrist"], placeholder_id=placeholder)
    collate = PaddedCollatorForActionPrediction(processor.tokenizer.model_max_length, processor.tokenizer.pad_token_id)
    tasks = ["reach the goal", "push the puck to the goal", "pick up the puck and place it at the goal"]
    batches = []
    for _ in range(count):
        frames = [{"observation": {k: rng.integers(0, 256, (1, 128, 128, 3), dtype=np.uint8)
                                   for k in ("image_primary", "image_wrist")},
                   "action": rng.uniform(-1, 1, (8, ACTION_DIM)).astype(np.float32),
                   "language_instruction": tasks[int(rng.integers(len(tasks)))].encode(), "dataset_name": b"metaworld_mt"}
                  for _ in range(batch_size)]
        batches.append(collate([transform(f) for f in frames]))
    return batches


def run_variant(variant: dict[str, Any], steps: int, warmup: int, batch_size: int) -> dict[str, Any]:
    """One variant in this process: the step's time, FLOPs, MFU and the loss at every step."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from prismatic.conf.vla import VLAConfig
    from prismatic.models.action_heads import PARALLEL_HEADS
    from prismatic.training import distributed
    from prismatic.training.fsdp import FSDPStrategy
    from prismatic.training.metrics import ActionMetrics
    from prismatic.training.model_init import build_sharded_model
    from prismatic.training.optim import build_optimizer
    from prismatic.training.train import optimizer_step

    cores = cpu_cores()
    threads = threads_for(variant["threads"], cores)
    torch.set_num_threads(threads)
    ctx = distributed.init_distributed()
    vla = dataclasses.replace(VLAConfig.named(RECIPE), action_dim=ACTION_DIM, per_device_batch_size=batch_size,
                              enable_mixed_precision_training=variant["bf16"])
    torch.manual_seed(0)
    strategy = FSDPStrategy(vla.train_strategy, variant["bf16"], True, False, fsdp_at_world_size_1=variant["fsdp"],
                            cpu_attention_fp32=variant.get("attention_fp32", True))
    model, processor, _ = build_sharded_model(vla, None, None, lambda m: strategy.shard(m, ctx.device, 1), ctx.device,
                                              True)
    placeholder = processor.tokenizer.pad_token_id if vla.action_head in PARALLEL_HEADS else None
    batches = quickstart_batches(model.action_tokenizer, processor, placeholder, 4, batch_size)
    metrics = ActionMetrics(["metaworld_mt"], model.action_tokenizer, ctx.device, vla.action_chunk)
    for b in batches:
        b["dataset_ids"] = metrics.dataset_ids(b["dataset_names"])
    model.train()
    optimizer = build_optimizer(model, vla.learning_rate, vla.weight_decay)

    with FlopCounterMode(display=False) as counter:  # one forward + backward, not stepped
        with strategy.autocast(model, ctx.device):
            model(**{k: batches[0][k] for k in ("input_ids", "attention_mask", "pixel_values", "labels")}).loss.backward()
    optimizer.zero_grad(set_to_none=True)
    step_flops = counter.get_total_flops()

    times, losses = [], []
    for i in range(warmup + steps):
        t0 = time.perf_counter()
        optimizer_step(model, optimizer, [batches[i % len(batches)]], metrics, strategy, ctx.device, vla.max_grad_norm, 1)
        row = metrics.reduce()
        if i >= warmup:
            times.append(time.perf_counter() - t0)
        losses.append(row["loss"])
    step_s = sorted(times)[len(times) // 2]
    peak = matmul_flops_per_s(torch.bfloat16 if variant["bf16"] else torch.float32)
    return {**variant, "threads": threads, "cores": cores, "step_s": step_s, "steps_per_s": 1 / step_s,
            "samples_per_s": batch_size / step_s, "step_gflop": step_flops / 1e9, "matmul_gflops": peak / 1e9,
            "mfu": step_flops / step_s / peak, "losses": losses}


def measure(steps: int = 20, warmup: int = 3, batch_size: int = 32, rounds: int = 1) -> list[dict[str, Any]]:
    """Every variant in a fresh subprocess (``python -m prismatic.bench.train_speed``), ``rounds`` times in turn (so
    the machine's drift falls on all of them); their rows in order, each with the median step time over the rounds
    and every round's time in ``round_step_s``."""
    runs: list[list[dict[str, Any]]] = [[] for _ in VARIANTS]
    for _ in range(rounds):
        for i in range(len(VARIANTS)):
            job = {"variant": i, "steps": steps, "warmup": warmup, "batch_size": batch_size}
            out = subprocess.run([sys.executable, "-m", "prismatic.bench.train_speed", json.dumps(job)],
                                 capture_output=True, text=True, env={**os.environ, "WANDB_MODE": "disabled"})
            if out.returncode != 0:
                raise SystemExit(f"variant {VARIANTS[i]['name']!r} failed:\n{out.stderr[-3000:]}")
            runs[i].append(json.loads(out.stdout.strip().splitlines()[-1]))
    rows = []
    for per_round in runs:
        times = sorted(r["step_s"] for r in per_round)
        step_s = times[len(times) // 2]
        row = dict(per_round[0], step_s=step_s, steps_per_s=1 / step_s, samples_per_s=batch_size / step_s,
                   round_step_s=[r["step_s"] for r in per_round])
        row["mfu"] = row["step_gflop"] * 1e9 / step_s / (row["matmul_gflops"] * 1e9)
        rows.append(row)
    return rows


if __name__ == "__main__":  # one variant: python -m prismatic.bench.train_speed '{"variant": 0, ...}'
    job = json.loads(sys.argv[1])
    print(json.dumps(run_variant(VARIANTS[job["variant"]], job["steps"], job["warmup"], job["batch_size"])))
