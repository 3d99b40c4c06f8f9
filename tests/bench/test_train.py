"""The training benchmark's rows: each variant runs the real training step in its own process and reports what it
ran (here the row of torch's default AdamW, one step of batch 2)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from prismatic.bench.train import VARIANTS


def _row(variant: int) -> dict:
    job = {"model_id": "tiny-dinosiglip+tiny-llama", "batch_size": 2, "steps": 1, "warmup": 0, "threads": 1,
           "variant": variant}
    out = subprocess.run([sys.executable, "-m", "prismatic.bench.train", json.dumps(job)], capture_output=True,
                         text=True, timeout=300, env={**os.environ, "WANDB_MODE": "disabled"})
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_the_default_adamw_row_runs_torch_s_default_implementation() -> None:
    """The first row is the trainer's (fused, ``tests/training/test_optim.py``); the second differs only there."""
    assert {**VARIANTS[0], "fused_adamw": False} == VARIANTS[1]
    row = _row(1)
    assert row["fused_adamw"] is False  # read from the optimizer the child built, not echoed from the variant
    assert row["stage"] == "full" and row["trainable_params"] > 100_000 and row["step_s"] > 0 and row["peak_mib"] > 0
