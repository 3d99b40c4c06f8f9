"""The trainer under ``torchrun --nproc_per_node 2`` (gloo) on a mixture of two tiny RLDS datasets with gradient
accumulation 2: metrics per dataset, sharded checkpoints, exact resume (full and LoRA), a save killed mid-way,
another world size, and the export of a sharded checkpoint."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from checkpoint_files import load_dcp
from repo_scripts import free_port

ROOT = Path(__file__).resolve().parents[2]
STEPS, HALF = 12, 6
#: a user dataset module (the trainer imports it on every rank) that SIGKILLs rank 1 inside the save of step 8,
#: after its model shards are written and before the checkpoint is complete
KILLER = '''
import os, signal
import torch.distributed as dist
import torch.distributed.checkpoint as dcp
if os.environ.get("KILL_IN_SAVE_OF_STEP"):
    _save, _calls = dcp.save, []
    def _dying_save(*args, **kwargs):
        out = _save(*args, **kwargs)
        _calls.append(1)
        if len(_calls) * 2 == int(os.environ["KILL_IN_SAVE_OF_STEP"]) and dist.get_rank() == 1:
            os.kill(os.getpid(), signal.SIGKILL)
        return out
    dcp.save = _dying_save
'''


def torchrun(data: Path, runs: Path, run_id: str, *args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_port", str(free_port()),
           str(ROOT / "vla_scripts/train.py"), "--vla.type", "tiny+mx-tiny-mix", "--data_root_dir", str(data),
           "--run_root_dir", str(runs), "--run_id", run_id, "--wandb", "false", "--data_threads", "1",
           "--torch_threads", "1", "--save_interval", "2", "--keep_last_checkpoints", "2", *args]
    return run_group(cmd, env={**os.environ, "OMP_NUM_THREADS": "1", **(env or {})})


def run_group(cmd: list[str], env: dict, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run ``cmd`` in its own process group and kill the whole group on a timeout (no orphaned ranks)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        raise AssertionError(f"{cmd} timed out after {timeout} s; stderr: {err[-4000:]}") from None
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def ok(proc: subprocess.CompletedProcess) -> None:
    assert proc.returncode == 0, proc.stderr[-5000:]


def metrics(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def mix(tmp_path_factory) -> tuple[Path, Path]:
    from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets

    root = tmp_path_factory.mktemp("mix")
    write_tiny_datasets(root / "data", episodes=6, steps=8, size=64, seed=0)
    (root / "killer.py").write_text(KILLER)
    return root / "data", root


@pytest.fixture(scope="module")
def straight(mix) -> Path:
    data, root = mix
    ok(torchrun(data, root / "runs", "straight", "--vla.max_steps", str(STEPS), "--dataset_modules",
                f"[{root / 'killer.py'}]"))
    return root / "runs" / "straight"


def test_mixture_metrics_per_dataset_add_up(straight) -> None:
    rows = metrics(straight)
    assert [r["step"] for r in rows] == list(range(1, STEPS + 1))
    names = ("bridge_orig", "fractal20220817_data")
    for r in rows:
        assert r["samples"] == 16  # 2 ranks x 4 x accumulation 2
        present = [n for n in names if f"{n}/samples" in r]
        assert sum(r[f"{n}/samples"] for n in present) == 16
        # Per-dataset means weighted by their samples give the overall mean (every sample has 7 action tokens).
        for key in ("action_accuracy", "l1_loss"):
            combined = sum(r[f"{n}/{key}"] * r[f"{n}/samples"] for n in present) / 16
            assert abs(combined - r[key]) < 1e-6, (key, r)
    assert all(any(f"{n}/samples" in r for r in rows) for n in names), "one dataset of the mixture was never seen"
    first, last = np.mean([r["loss"] for r in rows[:3]]), np.mean([r["loss"] for r in rows[-3:]])
    assert last < first


def test_each_rank_writes_only_its_shards(straight, tmp_path) -> None:
    step = straight / "checkpoints" / f"step-{STEPS:07d}"
    assert sorted(p.name for p in (straight / "checkpoints").iterdir()) == [f"step-{STEPS - 2:07d}", step.name]
    shards = sorted((step / "dcp").glob("__*_0.distcp"))
    assert [p.name for p in shards] == ["__0_0.distcp", "__1_0.distcp"]
    assert {p.name for p in step.glob("rank-*")} == {"rank-00000.json", "rank-00000.pt", "rank-00001.json",
                                                      "rank-00001.pt"}
    # Model + two AdamW moments in fp32: the shards add up to one copy, split about evenly.
    sizes = [p.stat().st_size for p in shards]
    n_params = sum(v.numel() for v in load_dcp(step).values() if v.dtype == torch.float32)
    assert 0.95 < sum(sizes) / (4 * n_params) < 1.15, (sizes, n_params)
    assert 0.35 < sizes[0] / sum(sizes) < 0.65
    # Each rank's data position is its own.
    states = [json.loads((step / f"rank-0000{r}.json").read_text())["data"] for r in (0, 1)]
    assert [s["rank"] for s in states] == [0, 1] and states[0]["samples_yielded"] == STEPS * 8


def test_six_steps_then_resume_to_twelve_equals_twelve_straight(straight, mix) -> None:
    data, root = mix
    ok(torchrun(data, root / "runs", "resumed", "--vla.max_steps", str(HALF), "--dataset_modules",
                f"[{root / 'killer.py'}]"))
    ok(torchrun(data, root / "runs", "resumed", "--vla.max_steps", str(STEPS), "--resume", "true",
                "--dataset_modules", f"[{root / 'killer.py'}]"))
    a, b = metrics(straight), metrics(root / "runs" / "resumed")
    assert [r["step"] for r in b] == list(range(1, STEPS + 1))
    for key in ("loss", "action_accuracy", "l1_loss", "grad_norm"):
        np.testing.assert_allclose([r[key] for r in b], [r[key] for r in a], rtol=0, atol=1e-6, err_msg=key)


@pytest.mark.slow
def test_a_save_killed_midway_leaves_the_previous_checkpoint_and_resume_is_exact(straight, mix) -> None:
    data, root = mix
    proc = torchrun(data, root / "runs", "killed", "--vla.max_steps", str(STEPS), "--dataset_modules",
                    f"[{root / 'killer.py'}]", env={"KILL_IN_SAVE_OF_STEP": "8"})
    assert proc.returncode != 0
    ckpts = root / "runs" / "killed" / "checkpoints"
    assert sorted(p.name for p in ckpts.iterdir()) == [".step-0000008.tmp", "step-0000004", "step-0000006"]
    ok(torchrun(data, root / "runs", "killed", "--vla.max_steps", str(STEPS), "--resume", "true",
                "--dataset_modules", f"[{root / 'killer.py'}]"))
    assert not list(ckpts.glob(".*.tmp"))
    a, b = metrics(straight), metrics(root / "runs" / "killed")
    assert [r["step"] for r in b] == list(range(1, STEPS + 1))
    np.testing.assert_allclose([r["loss"] for r in b], [r["loss"] for r in a], rtol=0, atol=1e-6)


def test_resume_on_another_world_size_stops_before_any_step(straight, mix) -> None:
    import dataclasses

    from prismatic.conf.vla import VLAConfig
    from prismatic.training.train import TrainConfig, train

    data, root = mix
    saved = json.loads((straight / "run_config.json").read_text())
    cfg = TrainConfig(vla=VLAConfig.named("tiny+mx-tiny-mix"), data_root_dir=data, run_root_dir=root / "runs",
                      run_id="straight", resume=True, wandb=False, data_threads=1, save_interval=2,
                      dataset_modules=saved["dataset_modules"])
    cfg = dataclasses.replace(cfg, vla=dataclasses.replace(cfg.vla, max_steps=STEPS + 2))
    before = (straight / "metrics.jsonl").read_text()
    with pytest.raises(ValueError, match="written by 2 ranks and this run has 1"):
        train(cfg)
    assert (straight / "metrics.jsonl").read_text() == before


def test_export_of_the_sharded_checkpoint_is_bf16_and_acts_like_it(straight, tmp_path, rng) -> None:
    from transformers import AutoModelForImageTextToText, AutoProcessor

    import prismatic  # noqa: F401  (registers the Auto classes)
    from prismatic.training.runs import export_run
    from prismatic.vla.prompting import vla_prompt
    from tiny_models import random_image

    hf = straight / "hf"  # exported at the end of the run, bf16 by default
    model = AutoModelForImageTextToText.from_pretrained(hf)
    assert {p.dtype for p in model.parameters()} == {torch.bfloat16}
    fp32 = AutoModelForImageTextToText.from_pretrained(export_run(straight, tmp_path / "fp32", dtype="fp32"))
    trained = load_dcp(straight / "checkpoints" / f"step-{STEPS:07d}")
    for name, tensor in fp32.state_dict().items():
        key = f"model.{name}"
        if key in trained:
            assert torch.equal(tensor, trained[key]), name
            assert torch.equal(model.state_dict()[name], trained[key].bfloat16()), name
    processor = AutoProcessor.from_pretrained(hf)
    for _ in range(3):
        inputs = processor(vla_prompt("move the blue square to the top right"), random_image(rng, 64))
        a = fp32.predict_action(**inputs, unnorm_key="bridge_orig")
        b = model.predict_action(**inputs.to(dtype=torch.bfloat16), unnorm_key="bridge_orig")
        assert a.shape == (7,)
        np.testing.assert_allclose(a, b, atol=0.02)


@pytest.mark.slow
def test_lora_from_a_checkpoint_saves_adapters_only_and_resumes_exactly(straight, mix, tmp_path) -> None:
    data, root = mix
    base = ["--vla.stage", "lora", "--vla.lora_rank", "4", "--pretrained_checkpoint", str(straight / "hf"),
            "--dataset_modules", f"[{root / 'killer.py'}]"]
    ok(torchrun(data, root / "runs", "lora-straight", "--vla.max_steps", str(STEPS), *base))
    ok(torchrun(data, root / "runs", "lora-resumed", "--vla.max_steps", str(HALF), *base))
    ok(torchrun(data, root / "runs", "lora-resumed", "--vla.max_steps", str(STEPS), "--resume", "true", *base))
    a, b = metrics(root / "runs" / "lora-straight"), metrics(root / "runs" / "lora-resumed")
    np.testing.assert_allclose([r["loss"] for r in b], [r["loss"] for r in a], rtol=0, atol=1e-6)
    step = root / "runs" / "lora-straight" / "checkpoints" / f"step-{STEPS:07d}"
    saved = load_dcp(step)
    model_keys = [k for k in saved if k.startswith("model.")]
    assert model_keys and all("lora_" in k for k in model_keys), model_keys[:5]
    from prismatic.models.checkpoint import load_checkpoint

    merged, _ = load_checkpoint(root / "runs" / "lora-straight" / "hf")
    assert not any("lora" in n for n, _ in merged.named_parameters())


@pytest.mark.slow
def test_the_l1_head_on_chunks_resumes_exactly_on_two_ranks(mix) -> None:
    """A parallel head (l1, 2-step chunks) on the mixture with accumulation 2: 3 steps + resume == 6 straight."""
    data, root = mix
    head = ["--vla.action_head", "l1", "--vla.action_chunk", "2", "--dataset_modules", f"[{root / 'killer.py'}]"]
    ok(torchrun(data, root / "runs", "l1-straight", "--vla.max_steps", "6", *head))
    ok(torchrun(data, root / "runs", "l1-resumed", "--vla.max_steps", "3", *head))
    ok(torchrun(data, root / "runs", "l1-resumed", "--vla.max_steps", "6", "--resume", "true", *head))
    a, b = metrics(root / "runs" / "l1-straight"), metrics(root / "runs" / "l1-resumed")
    assert [r["step"] for r in b] == list(range(1, 7)) and all(r["samples"] == 16 for r in b)
    assert all("bridge_orig/l1_loss" in r or "fractal20220817_data/l1_loss" in r for r in b)
    np.testing.assert_allclose([r["loss"] for r in b], [r["loss"] for r in a], rtol=0, atol=1e-6)


@pytest.mark.slow
def test_tokens_parallel_with_two_views_and_the_state_resumes_exactly_on_two_ranks(mix, rng) -> None:
    """The tokens-parallel head with a second camera (Bridge's image_1; Fractal has none, so its view is blank) and
    the 8-D state on the mixture, accumulation 2: 3 steps + resume == 6 straight, and the export acts on both."""
    data, root = mix
    extra = ["--vla.action_head", "tokens-parallel", "--vla.action_chunk", "2", "--vla.camera_views",
             "[primary, secondary]", "--vla.proprio_dim", "8", "--dataset_modules", f"[{root / 'killer.py'}]"]
    ok(torchrun(data, root / "runs", "inputs-straight", "--vla.max_steps", "6", *extra))
    ok(torchrun(data, root / "runs", "inputs-resumed", "--vla.max_steps", "3", *extra))
    ok(torchrun(data, root / "runs", "inputs-resumed", "--vla.max_steps", "6", "--resume", "true", *extra))
    a, b = metrics(root / "runs" / "inputs-straight"), metrics(root / "runs" / "inputs-resumed")
    assert [r["step"] for r in b] == list(range(1, 7)) and all(r["samples"] == 16 for r in b)
    np.testing.assert_allclose([r["loss"] for r in b], [r["loss"] for r in a], rtol=0, atol=1e-6)
    from prismatic.models.checkpoint import load_checkpoint
    from prismatic.vla.prompting import vla_prompt

    model, processor = load_checkpoint(root / "runs" / "inputs-straight" / "hf", dtype=torch.float32)
    assert model.config.num_images_in_input == 2 and model.config.proprio_dim == 8
    views = [rng.integers(0, 256, (64, 64, 3), dtype=np.uint8) for _ in range(2)]
    action = model.predict_action(**processor(vla_prompt("pick"), views), proprio=np.zeros(8),
                                  unnorm_key="bridge_orig")
    assert action.shape == (2, 7) and np.isfinite(action).all()


@pytest.mark.slow
def test_the_weights_average_is_sharded_resumes_exactly_and_is_exported_on_two_ranks(mix) -> None:
    """--vla.ema_decay on the mixture with accumulation 2: each rank averages its own shards, 3 steps + resume ==
    6 straight for the average too, and the run's export holds the average."""
    from prismatic.models.checkpoint import load_checkpoint

    data, root = mix
    ema = ["--vla.ema_decay", "0.9", "--dataset_modules", f"[{root / 'killer.py'}]"]
    ok(torchrun(data, root / "runs", "ema-straight", "--vla.max_steps", "6", *ema))
    ok(torchrun(data, root / "runs", "ema-resumed", "--vla.max_steps", "3", *ema))
    ok(torchrun(data, root / "runs", "ema-resumed", "--vla.max_steps", "6", "--resume", "true", *ema))
    a, b = metrics(root / "runs" / "ema-straight"), metrics(root / "runs" / "ema-resumed")
    np.testing.assert_allclose([r["loss"] for r in b], [r["loss"] for r in a], rtol=0, atol=1e-6)
    step = f"checkpoints/step-{6:07d}"
    straight, resumed = load_dcp(root / "runs" / "ema-straight" / step), load_dcp(root / "runs" / "ema-resumed" / step)
    averaged = [k for k in straight if k.startswith("ema.")]
    assert len(averaged) > 50 and set(averaged) == {k for k in resumed if k.startswith("ema.")}
    for k in averaged:
        torch.testing.assert_close(resumed[k], straight[k], rtol=0, atol=1e-6)
    assert sum(not torch.equal(straight[k], straight["model." + k[4:]]) for k in averaged) > 0.9 * len(averaged)
    sizes = [p.stat().st_size for p in sorted((root / "runs" / "ema-straight" / step / "dcp").glob("__*_0.distcp"))]
    assert len(sizes) == 2 and 0.35 < sizes[0] / sum(sizes) < 0.65  # the average is split with the rest
    model, _ = load_checkpoint(root / "runs" / "ema-straight" / "hf")
    params = dict(model.named_parameters())
    for k in averaged:
        assert torch.equal(params[k[4:]], straight[k].bfloat16()), k
