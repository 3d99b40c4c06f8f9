"""Gradient accumulation 1, 2 and 4, in one process and on two ranks, give the same loss and the same weights
after one optimizer step as one big batch of the same samples (to 1e-5)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from repo_scripts import free_port
from training.accumulation_worker import run

WORKER = Path(__file__).with_name("accumulation_worker.py")


def load(path: Path) -> dict:
    return torch.load(path, weights_only=True)


def assert_same(a: dict, b: dict) -> None:
    for key in ("loss", "action_accuracy", "l1_loss", "ds_a/action_accuracy", "ds_b/l1_loss"):
        assert abs(a["metrics"][key] - b["metrics"][key]) < 1e-5, (key, a["metrics"][key], b["metrics"][key])
    assert a["weights"].keys() == b["weights"].keys()
    worst = max((a["weights"][k] - b["weights"][k]).abs().max().item() for k in a["weights"])
    assert worst < 1e-5, worst


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict:
    """One big batch of all 8 samples in one process (a world of one)."""
    out = tmp_path_factory.mktemp("acc") / "ref.pt"
    run(out, 1)
    return load(out)


@pytest.mark.parametrize("accumulation", [2, 4])
def test_accumulation_in_one_process_equals_one_big_batch(accumulation, reference, tmp_path) -> None:
    run(tmp_path / "acc.pt", accumulation)
    assert_same(load(tmp_path / "acc.pt"), reference)
    assert reference["metrics"]["samples"] == 8


def test_accumulation_on_two_ranks_equals_one_big_batch(reference, tmp_path) -> None:
    for accumulation in (1, 2):
        out = tmp_path / f"ddp{accumulation}.pt"
        cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_port", str(free_port()),
               str(WORKER), str(out), str(accumulation)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300,
                              env={**os.environ, "OMP_NUM_THREADS": "1"})
        assert proc.returncode == 0, proc.stderr[-4000:]
        assert_same(load(out), reference)
