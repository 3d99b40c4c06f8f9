"""The quick start's step benchmark: its batches have the quick start's shape, and a variant's row reports what its
process ran (the module kind, the threads it set, FLOPs and a utilization in (0, 1))."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from prismatic.bench.train_speed import VARIANTS, matmul_flops_per_s, threads_for


def test_the_variants_compare_the_old_settings_with_the_new() -> None:
    assert VARIANTS[0]["fsdp"] and VARIANTS[0]["threads"] == "half" and not VARIANTS[0]["bf16"]
    assert any(not v["fsdp"] and v["threads"] == "all" and not v["bf16"] for v in VARIANTS)
    assert threads_for("half", 2) == 1 and threads_for("all", 2) == 2 and threads_for("half", 1) == 1


def test_the_matmul_rate_is_a_rate() -> None:
    import torch

    rate = matmul_flops_per_s(torch.float32, n=256, repeats=2)
    assert 1e8 < rate < 1e14


def test_a_plain_variant_row_holds_the_step_it_ran() -> None:
    plain = next(i for i, v in enumerate(VARIANTS) if not v["fsdp"] and not v["bf16"] and v["threads"] == "half")
    job = {"variant": plain, "steps": 2, "warmup": 0, "batch_size": 4}
    out = subprocess.run([sys.executable, "-m", "prismatic.bench.train_speed", json.dumps(job)], capture_output=True,
                         text=True, timeout=600, env={**os.environ, "WANDB_MODE": "disabled"})
    assert out.returncode == 0, out.stderr[-3000:]
    row = json.loads(out.stdout.strip().splitlines()[-1])
    assert row["threads"] == max(1, row["cores"] // 2) and row["fsdp"] is False
    assert row["step_gflop"] > 0.5 and 0 < row["mfu"] < 1 and len(row["losses"]) == 2
    assert row["samples_per_s"] == 4 / row["step_s"]
