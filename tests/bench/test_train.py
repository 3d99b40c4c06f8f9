"""The training benchmark's rows: each variant runs the real training step in its own process and reports what it
ran (here the row of torch's default AdamW beside the trainer's fused one, one step of batch 2)."""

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


def test_the_default_adamw_row_runs_beside_the_fused_one() -> None:
    assert VARIANTS[0].get("fused_adamw", True) and VARIANTS[1]["fused_adamw"] is False
    rows = [_row(0), _row(1)]
    assert [r["fused_adamw"] for r in rows] == [True, False]
    for r in rows:
        assert r["stage"] == "full" and r["trainable_params"] > 100_000 and r["step_s"] > 0 and r["peak_mib"] > 0
