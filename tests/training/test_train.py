"""The training entrypoint on tiny configs: in-process (a world of one) and under torchrun with two CPU ranks."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tiny_models import random_image

from repo_scripts import free_port

from prismatic.conf.vla import VLAConfig
from prismatic.training.train import TrainConfig, train
from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bridge_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bridge")
    write_tiny_datasets(out, episodes=6, steps=8, size=64, seed=0)
    return out


def tiny_cfg(data_dir: Path, run_root: Path, run_id: str, **vla_overrides) -> TrainConfig:
    vla = dataclasses.replace(VLAConfig.named("tiny+mx-tiny-bridge"), **vla_overrides)
    return TrainConfig(vla=vla, data_root_dir=data_dir, run_root_dir=run_root, run_id=run_id, wandb=False,
                       data_threads=1, save_interval=1000, export_at_end=False)


def metrics(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def test_loss_falls_and_the_export_loads_and_acts(bridge_dir, tmp_path, rng) -> None:
    from prismatic.models.checkpoint import load_checkpoint
    from prismatic.vla.prompting import vla_prompt

    cfg = dataclasses.replace(tiny_cfg(bridge_dir, tmp_path, "falls", max_steps=24), export_at_end=True)
    run_dir = train(cfg)
    rows = metrics(run_dir)
    assert [r["step"] for r in rows] == list(range(1, 25))
    assert {"loss", "action_accuracy", "l1_loss", "lr", "step_time", "samples_per_sec", "grad_norm"} <= set(rows[0])
    first, last = np.mean([r["loss"] for r in rows[:4]]), np.mean([r["loss"] for r in rows[-4:]])
    assert last < 0.7 * first, (first, last)
    model, processor = load_checkpoint(run_dir / "hf")
    assert set(model.norm_stats) == {"bridge_orig"}
    assert json.loads((run_dir / "dataset_statistics.json").read_text()) == model.norm_stats
    action = model.predict_action(**processor(vla_prompt("move the red square to the top left"), random_image(rng, 64)),
                                  unnorm_key="bridge_orig")
    assert action.shape == (7,) and np.isfinite(action).all()


def test_resume_continues_exactly(bridge_dir, tmp_path) -> None:
    straight = train(dataclasses.replace(tiny_cfg(bridge_dir, tmp_path, "straight", max_steps=6), save_interval=3))
    first = train(tiny_cfg(bridge_dir, tmp_path, "resumed", max_steps=3))
    resumed = train(dataclasses.replace(tiny_cfg(bridge_dir, tmp_path, "resumed", max_steps=6), resume=True))
    assert resumed == first
    a, b = metrics(straight), metrics(resumed)
    assert [r["step"] for r in b] == list(range(1, 7))
    np.testing.assert_allclose([r["loss"] for r in b], [r["loss"] for r in a], rtol=0, atol=1e-6)
    np.testing.assert_allclose([r["action_accuracy"] for r in b], [r["action_accuracy"] for r in a], atol=1e-6)


def test_memorizes_a_tiny_dataset(tmp_path) -> None:
    data = tmp_path / "one"
    write_tiny_datasets(data, episodes=2, steps=6, size=64, seed=3)
    cfg = tiny_cfg(data, tmp_path, "memorize", max_steps=400, learning_rate=3e-3, target_action_accuracy=0.95,
                   accuracy_window=5)
    rows = metrics(train(cfg))
    assert len(rows) < 400, "stopped by the step limit, not by reaching the target accuracy"
    assert np.mean([r["action_accuracy"] for r in rows[-5:]]) >= 0.95


def test_config_errors(bridge_dir, tmp_path) -> None:
    with pytest.raises(ValueError, match="not divisible by per_device_batch_size=3"):
        train(tiny_cfg(bridge_dir, tmp_path, "bad-batch", per_device_batch_size=3))
    with pytest.raises(FileNotFoundError, match="run_config.json is missing"):
        train(dataclasses.replace(tiny_cfg(bridge_dir, tmp_path, "never-ran"), resume=True))
    train(tiny_cfg(bridge_dir, tmp_path, "once", max_steps=1))
    with pytest.raises(ValueError, match=r"config differs from the saved run \(learning_rate"):
        train(dataclasses.replace(tiny_cfg(bridge_dir, tmp_path, "once", max_steps=2, learning_rate=0.5), resume=True))
    with pytest.raises(FileExistsError, match="pass --resume"):
        train(tiny_cfg(bridge_dir, tmp_path, "once", max_steps=2))


@pytest.mark.parametrize("vla_type", ["tiny+lora-tiny-bridge"])
def test_torchrun_two_cpu_ranks_lora_from_random_weights(vla_type: str, bridge_dir, tmp_path) -> None:
    """LoRA on a random base saves the base too (there is no checkpoint to re-read it from); the export merges."""
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_port", str(free_port()),
           str(ROOT / "vla_scripts/train.py"), "--vla.type", vla_type, "--vla.per_device_batch_size", "4",
           "--vla.max_steps", "3", "--save_interval", "2", "--data_root_dir", str(bridge_dir), "--run_root_dir",
           str(tmp_path), "--run_id", "ddp", "--wandb", "false", "--data_threads", "1"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-4000:]
    run_dir = tmp_path / "ddp"
    rows = metrics(run_dir)
    assert [r["step"] for r in rows] == [1, 2, 3] and all(np.isfinite(r["loss"]) for r in rows)
    assert sorted(p.name for p in (run_dir / "checkpoints").iterdir()) == ["step-0000002", "step-0000003"]
    from prismatic.models.checkpoint import load_checkpoint

    model, _ = load_checkpoint(run_dir / "hf")  # LoRA merged into plain weights
    assert not any("lora" in n for n, _ in model.named_parameters())


def test_cpu_threads_are_the_cores_per_rank_at_most_omp_num_threads(monkeypatch) -> None:
    """A rank takes its share of the cores, never more than OMP_NUM_THREADS when a caller set it (the experiment
    runner's parallel quick starts get one each; without the cap each took every core and they fought over them)."""
    from prismatic.training.train import cpu_threads_per_rank

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(8)), raising=False)
    for env, expected in [({}, 8), ({"LOCAL_WORLD_SIZE": "2"}, 4), ({"OMP_NUM_THREADS": "1"}, 1),
                          ({"OMP_NUM_THREADS": "16"}, 8), ({"LOCAL_WORLD_SIZE": "4", "OMP_NUM_THREADS": "3"}, 2),
                          ({"OMP_NUM_THREADS": "junk"}, 8)]:
        monkeypatch.delenv("LOCAL_WORLD_SIZE", raising=False)
        monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
        for key, value in env.items():
            monkeypatch.setenv(key, value)
        assert cpu_threads_per_rank() == expected, env
