"""The prepared GPU check (``scripts/gpu_check.sh`` -> ``prismatic.bench.gpu_check``) in its CPU mode: the same code
on the tiny model prints a row for every part; the shell script refuses to start without a GPU."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]


def test_cpu_tiny_mode_prints_a_row_for_every_part() -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    out = subprocess.run([sys.executable, "-m", "prismatic.bench.gpu_check", "--device", "cpu", "--tiny",
                          "--fsdp-layers", "2", "--steps", "1"],
                         capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = out.stdout.strip().splitlines()
    assert lines[0].startswith("GPU check: CPU") and "tiny-dinosiglip+tiny-llama" in lines[0]
    rows = [line for line in lines if line.startswith("| ") and not line.startswith("| part")]
    parts = [row.split(" | ")[0].strip("| ") for row in rows]
    # the bandwidth row, then generate / greedy loop / static cache at batch 1 and 8 (compiled rows: CUDA only)
    assert parts == ["lora", "fsdp"] + ["inference"] * 7, out.stdout
    assert not any("ERROR" in row or "skipped" in row for row in rows), out.stdout
    assert "LoRA r=32, batch 8" in rows[0] and "steps/s" in rows[0]
    assert "LLM cut to 2 of 3 layers" in rows[1] and "steps/s" in rows[1]
    assert "bandwidth limit" in rows[2] and "ms per step" in rows[2]
    paths = [(False, False), (True, False), (False, True)]
    assert [("generate" in r, "static_cache=True" in r) for r in rows[3:]] == paths * 2
    assert ["batch 1" in r for r in rows[3:]] == [True] * 3 + [False] * 3
    assert all("ms (" in r and "actions/s" in r for r in rows[3:])
    assert "ms per decode step" in rows[3]


@pytest.mark.skipif(shutil.which("nvidia-smi") is not None, reason="this machine has nvidia-smi")
def test_the_script_stops_with_a_clear_message_without_a_gpu() -> None:
    out = subprocess.run(["bash", str(ROOT / "scripts/gpu_check.sh")], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "no GPU here" in out.stderr and out.stdout == ""


def test_an_error_in_one_part_is_its_row_and_the_next_part_runs(monkeypatch) -> None:
    from prismatic.bench import gpu_check

    def boom(s, device):
        raise RuntimeError("CUDA out of memory | first line\nsecond line")

    monkeypatch.setattr(gpu_check, "init_group", lambda device: None)  # no process group left in this process
    monkeypatch.setattr(gpu_check, "part_lora", boom)
    monkeypatch.setattr(gpu_check, "part_fsdp", lambda s, device: gpu_check.Row("fsdp", "ran"))
    rows = gpu_check.run(gpu_check.Settings(device="cpu", parts=("lora", "fsdp")), log=lambda *a, **k: None)
    assert [(r.part, r.note) for r in rows] == [("lora", "ERROR RuntimeError: CUDA out of memory / first line"),
                                              ("fsdp", "")]


def test_fsdp_retries_with_fewer_layers_after_out_of_memory(monkeypatch) -> None:
    from prismatic.bench import gpu_check

    calls = []

    def steps(s, device, layers):
        calls.append(layers)
        if len(calls) == 1:
            raise torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 2.00 GiB")
        return 0.5

    monkeypatch.setattr(gpu_check, "_fsdp_steps", steps)
    s = gpu_check.Settings(model_id="tiny-dinosiglip+tiny-llama", device="cpu", fsdp_layers=3)
    row = gpu_check.part_fsdp(s, torch.device("cpu"))
    assert calls == [3, 2]
    assert "LLM cut to 2 of 3 layers: retried after out of memory" in row.what
    assert row.note.startswith("out of memory at 3 layers") and row.speed.startswith("2.00 steps/s")


def test_the_fsdp_part_keeps_every_layer_that_fits() -> None:
    from prismatic.bench.gpu_check import fsdp_layers_that_fit

    assert fsdp_layers_that_fit("tiny-dinosiglip+tiny-llama", 1e12, 8, 40)[:2] == (3, 3)
    assert fsdp_layers_that_fit("tiny-dinosiglip+tiny-llama", 0.0, 8, 40)[:2] == (1, 3)
