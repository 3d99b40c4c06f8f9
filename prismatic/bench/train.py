"""Training throughput and peak memory of the training step, per variant (``scripts/bench_train.py``).

Each variant (training stage x mixed precision x activation checkpointing, and the trainer's fused AdamW against
torch's default implementation) runs the real training step: the model from ``prismatic.models.materialize``, the
stage from ``prismatic.training.stages``, ``prismatic.training.fsdp``'s strategy (a world of one: FSDP2 on a GPU,
the plain module on the CPU), AdamW with gradient clipping, on synthetic batches of the model's input shape. :func:`measure_variants` runs every variant in
its own subprocess (``python -m prismatic.bench.train``) so that its peak memory (CUDA's max allocated, or the
process's peak RSS on the CPU) is its own.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time

VARIANTS = [
    {"stage": "full", "mixed_precision": False, "checkpointing": False},
    {"stage": "full", "mixed_precision": False, "checkpointing": False, "fused_adamw": False},
    {"stage": "full", "mixed_precision": True, "checkpointing": False},
    {"stage": "full", "mixed_precision": False, "checkpointing": True},
    {"stage": "lora", "mixed_precision": False, "checkpointing": False},
    {"stage": "frozen-vision", "mixed_precision": False, "checkpointing": False},
]


def run_variant(model_id: str, batch_size: int, steps: int, warmup: int, variant: dict) -> dict:
    import torch

    from prismatic.conf.models import ModelConfig
    from prismatic.models.materialize import build_vla, vla_config
    from prismatic.training import distributed
    from prismatic.training.fsdp import FSDPStrategy
    from prismatic.training.optim import build_optimizer
    from prismatic.training.stages import LoRAConfig, apply_stage, count_parameters

    ctx = distributed.init_distributed()
    torch.manual_seed(0)
    config = vla_config(ModelConfig.named(model_id))
    model = apply_stage(build_vla(config), variant["stage"], LoRAConfig(rank=32))
    _, trainable = count_parameters(model)
    strategy = FSDPStrategy("fsdp-full-shard", variant["mixed_precision"], True, variant["checkpointing"])
    model = strategy.shard(model.to(ctx.device), ctx.device, 1)  # on the CPU the plain module (training/fsdp.py)
    model.train()
    optimizer = build_optimizer(model, 1e-4, 0.0, fused=variant.get("fused_adamw", True))
    size, channels = config.image_sizes[0], 3 * config.num_backbones
    seq = 20 + 8  # prompt + space + 7 action tokens + EOS
    ids = torch.randint(3, config.text_config.vocab_size - 64 - 300, (batch_size, seq), device=ctx.device)
    ids[:, 0] = 1
    labels = ids.clone()
    labels[:, :-8] = -100
    pixels = torch.randn(batch_size, channels, size, size, device=ctx.device)
    if ctx.device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    times = []
    for i in range(warmup + steps):
        if ctx.device.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        with strategy.autocast(model, ctx.device):  # bf16 mixed precision on a plain module; FSDP2 casts itself
            loss = model(input_ids=ids, pixel_values=pixels, labels=labels).loss
        loss.backward()
        torch.nn.utils.clip_grad_norm_([p for p in model.parameters() if p.requires_grad], 1.0)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        if ctx.device.type == "cuda":
            torch.cuda.synchronize()
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    if ctx.device.type == "cuda":
        peak_mib = torch.cuda.max_memory_allocated() / 2**20
    else:
        peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    step = sorted(times)[len(times) // 2]
    return {**variant, "fused_adamw": bool(optimizer.defaults["fused"]), "trainable_params": trainable,
            "step_s": step, "samples_per_s": batch_size / step, "peak_mib": peak_mib, "device": str(ctx.device)}


def measure_variants(model_id: str, batch_size: int, steps: int, warmup: int, threads: int = 1) -> list[dict]:
    """:func:`run_variant` for every entry of :data:`VARIANTS`, each in a fresh subprocess; returns their rows."""
    rows = []
    for i in range(len(VARIANTS)):
        job = {"model_id": model_id, "batch_size": batch_size, "steps": steps, "warmup": warmup, "threads": threads,
               "variant": i}
        cmd = [sys.executable, "-m", "prismatic.bench.train", json.dumps(job)]
        out = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "WANDB_MODE": "disabled"})
        if out.returncode != 0:
            raise SystemExit(f"variant {VARIANTS[i]} failed:\n{out.stderr[-3000:]}")
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    return rows


def _child(job: dict) -> None:
    """One variant in this (fresh) process; prints its row as the last line of JSON."""
    import torch

    torch.set_num_threads(job["threads"])
    print(json.dumps(run_variant(job["model_id"], job["batch_size"], job["steps"], job["warmup"],
                                 VARIANTS[job["variant"]])))


if __name__ == "__main__":  # the subprocess of measure_variants: python -m prismatic.bench.train '{...}'
    _child(json.loads(sys.argv[1]))
