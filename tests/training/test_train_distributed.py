"""The trainer under ``torchrun --nproc_per_node 2`` (gloo) on a mixture of two tiny RLDS datasets with gradient
accumulation 2: metrics per dataset, sharded checkpoints, exact resume (full and LoRA), a save killed mid-way,
a resume on another world size (1 -> 2 ranks, and 2 -> 1 among the slow tests), and the export of a sharded
checkpoint."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from checkpoint_files import flatten, load_dcp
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
#: a user dataset module that, after a resume has loaded its checkpoint, gathers the full model, optimizer and
#: average on rank 0 into $GATHER_AFTER_LOAD (what the resumed ranks hold, to compare with what was saved)
GATHER = '''
import os, torch, torch.distributed as dist
from torch.distributed.checkpoint.state_dict import StateDictOptions, get_model_state_dict, get_optimizer_state_dict
from prismatic.training.checkpointing import CheckpointManager
if os.environ.get("GATHER_AFTER_LOAD"):
    _load = CheckpointManager.load
    def _gathering_load(path, model, optimizer, device=None, extra=None):
        out = _load(path, model, optimizer, device, extra)
        full = StateDictOptions(full_state_dict=True, cpu_offload=True)
        state = {"model": get_model_state_dict(model, options=full),
                 "optim": get_optimizer_state_dict(model, optimizer, options=full),
                 **{k: {n: t.full_tensor() if hasattr(t, 'full_tensor') else t.detach().cpu() for n, t in v.items()}
                    for k, v in (extra or {}).items()}}  # one CPU process trains a plain module: no DTensors
        if dist.get_rank() == 0:
            torch.save(state, os.environ["GATHER_AFTER_LOAD"])
        return out
    CheckpointManager.load = staticmethod(_gathering_load)
'''


def torchrun(data: Path, runs: Path, run_id: str, *args: str, env: dict | None = None, nproc: int = 2
             ) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "torch.distributed.run", f"--nproc_per_node={nproc}", "--master_port", str(free_port()),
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
    (root / "gather.py").write_text(GATHER)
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
    """The first call stops after step 6 of a 12-step run (``--stop_after_step``: checkpointed, not exported)."""
    data, root = mix
    ok(torchrun(data, root / "runs", "resumed", "--vla.max_steps", str(STEPS), "--stop_after_step", str(HALF),
                "--dataset_modules", f"[{root / 'killer.py'}]"))
    assert not (root / "runs" / "resumed" / "hf").exists()
    assert (root / "runs" / "resumed" / "checkpoints" / f"step-{HALF:07d}").is_dir()
    ok(torchrun(data, root / "runs", "resumed", "--vla.max_steps", str(STEPS), "--resume", "true",
                "--dataset_modules", f"[{root / 'killer.py'}]"))
    assert (root / "runs" / "resumed" / "hf" / "config.json").is_file()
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


def test_a_resume_that_cannot_keep_the_global_batch_says_what_to_pass(straight, mix) -> None:
    import dataclasses

    from prismatic.conf.vla import VLAConfig
    from prismatic.training.train import TrainConfig, train

    data, root = mix
    saved = json.loads((straight / "run_config.json").read_text())
    cfg = TrainConfig(vla=VLAConfig.named("tiny+mx-tiny-mix"), data_root_dir=data, run_root_dir=root / "runs",
                      run_id="straight", resume=True, wandb=False, data_threads=1, save_interval=2,
                      dataset_modules=saved["dataset_modules"])
    # one rank (this process) with 5 a device: 16 is no multiple of 5
    cfg = dataclasses.replace(cfg, vla=dataclasses.replace(cfg.vla, max_steps=STEPS + 2, per_device_batch_size=5))
    before = (straight / "metrics.jsonl").read_text()
    with pytest.raises(ValueError, match="pass --vla.per_device_batch_size 4 \\(accumulation 4 follows\\)"):
        train(cfg)
    assert (straight / "metrics.jsonl").read_text() == before


@pytest.fixture(scope="module")
def one_rank(mix) -> Path:
    """The same experiment uninterrupted on one rank (accumulation 4), every checkpoint kept."""
    data, root = mix
    ok(torchrun(data, root / "runs", "one-rank", "--vla.max_steps", str(STEPS), "--keep_last_checkpoints", "12",
                "--dataset_modules", f"[{root / 'gather.py'}]", nproc=1))
    return root / "runs" / "one-rank"


def resume_on(source: Path, run_id: str, nproc: int, mix: tuple[Path, Path], *args: str) -> tuple[Path, dict, str]:
    """Copy ``source`` as it stood at step HALF and resume it on ``nproc`` ranks to STEPS; returns the run, the
    state the resumed ranks held right after loading (gathered), and the run's log."""
    data, root = mix
    run = copy_run_until(source, root / "runs" / run_id, HALF)
    gathered = root / f"{run_id}-gathered.pt"
    proc = torchrun(data, root / "runs", run_id, "--vla.max_steps", str(STEPS), "--resume", "true",
                    "--keep_last_checkpoints", "12", "--dataset_modules", f"[{root / 'gather.py'}]",
                    *args, env={"GATHER_AFTER_LOAD": str(gathered)}, nproc=nproc)
    ok(proc)
    return run, flatten(torch.load(gathered, weights_only=True)), proc.stderr + proc.stdout


def check_resumed(run: Path, gathered: dict, log: str, source: Path, reference: Path, other: Path,
                  before: int, after: int) -> dict:
    """What a resume on another world size guarantees; returns the measured numbers."""
    # 1. the resumed ranks hold exactly what was saved at step HALF: weights and both AdamW moments and steps
    saved = load_dcp(source / "checkpoints" / f"step-{HALF:07d}")
    assert set(gathered) == set(saved)
    assert all(torch.equal(gathered[k], saved[k]) for k in saved), [k for k in saved if not torch.equal(gathered[k], saved[k])]
    # 2. the schedule and the global batch are kept; the accumulation adapted
    rows, ref = metrics(run), metrics(reference)
    assert [r["step"] for r in rows] == list(range(1, STEPS + 1))
    assert [r["samples"] for r in rows] == [16] * STEPS
    assert [r["lr"] for r in rows] == [r["lr"] for r in ref]
    assert [r["loss"] for r in rows[:HALF]] == [r["loss"] for r in metrics(source)[:HALF]]
    # 3. the losses go on within the noise of an uninterrupted run: two uninterrupted runs that differ only in data
    # order (1 and 2 ranks, same start) set the scale; a re-dealt stream is one more data order
    tail = slice(HALF, STEPS)
    diff = np.abs(np.array([r["loss"] for r in rows[tail]]) - [r["loss"] for r in ref[tail]])
    noise = np.abs(np.array([r["loss"] for r in metrics(other)[tail]]) - [r["loss"] for r in ref[tail]])
    assert diff.mean() <= 2 * noise.mean(), (diff, noise)
    # 4. every dataset within one global batch of its share of the mixture (weights 1:1 x transitions)
    stats = json.loads((run / "dataset_statistics.json").read_text())
    total = sum(s["num_transitions"] for s in stats.values())
    counts = {n: sum(r.get(f"{n}/samples", 0) for r in rows) for n in stats}
    for n, s in stats.items():
        assert abs(counts[n] - STEPS * 16 * s["num_transitions"] / total) <= 16, counts
    # 5. the run records the resume
    history = json.loads((run / "run_config.json").read_text())["history"]
    assert [(h["step"], h["world_size_before"], h["world_size_after"]) for h in history] == [(HALF, before, after)]
    assert f"resumed at step {HALF} on {after} ranks (checkpoint written by {before})" in log
    return {"loss_diff": diff.tolist(), "noise": noise.tolist(), "counts": counts}


@pytest.mark.slow  # 90 s with its fixture; the default run keeps six-then-twelve on two ranks
def test_one_rank_resumed_on_two_reshards_exactly_and_keeps_batch_schedule_and_mixture(one_rank, straight, mix
                                                                                          ) -> None:
    run, gathered, log = resume_on(one_rank, "one-to-two", 2, mix)
    measured = check_resumed(run, gathered, log, one_rank, one_rank, straight, before=1, after=2)
    print(json.dumps(measured))
    # the re-dealt stream resumes exactly at its own world size: 8 -> 12 again from its step-8 checkpoint
    again = resume_from(run, "one-to-two-again", 8, mix)
    np.testing.assert_array_equal([r["loss"] for r in metrics(again)], [r["loss"] for r in metrics(run)])


def copy_run_until(source: Path, run: Path, step: int) -> Path:
    """A copy of the run directory ``source`` as it stood at ``step`` (later checkpoints and the export dropped)."""
    shutil.copytree(source, run, ignore=shutil.ignore_patterns("hf", "step-*.pt"))
    for ckpt in (run / "checkpoints").iterdir():
        if int(ckpt.name.split("-")[1]) > step:
            shutil.rmtree(ckpt)
    return run


def resume_from(source: Path, run_id: str, step: int, mix: tuple[Path, Path]) -> Path:
    """``source`` as it stood at ``step``, resumed to STEPS on two ranks."""
    data, root = mix
    run = copy_run_until(source, root / "runs" / run_id, step)
    ok(torchrun(data, root / "runs", run_id, "--vla.max_steps", str(STEPS), "--resume", "true",
                "--dataset_modules", f"[{root / 'gather.py'}]"))
    return run


@pytest.mark.slow
def test_two_ranks_resumed_on_one_with_accumulation_doubled_and_the_average(one_rank, straight, mix) -> None:
    data, root = mix
    ok(torchrun(data, root / "runs", "two-to-one", "--vla.max_steps", str(HALF), "--keep_last_checkpoints", "12",
                "--vla.ema_decay", "0.9", "--dataset_modules", f"[{root / 'gather.py'}]"))
    source = root / "runs" / "two-to-one"
    run, gathered, log = resume_on(source, "two-to-one-resumed", 1, mix, "--vla.ema_decay", "0.9")
    assert any(k.startswith("ema.") for k in gathered)  # the average resharded too (compared with the rest)
    assert "1 ranks x 4 x 4 accumulation" in log
    measured = check_resumed(run, gathered, log, source, straight, one_rank, before=2, after=1)
    print(json.dumps(measured))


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
def test_bf16_mixed_precision_on_two_ranks_resumes_exactly(mix) -> None:
    """bf16 mixed precision (FSDP2's bf16 parameters, the attention in fp32 on the CPU) on the mixture with
    accumulation 2: 3 steps + resume == 6 straight, and it trains as the fp32 run does."""
    data, root = mix
    bf16 = ["--vla.enable_mixed_precision_training", "true", "--force_cpu_bf16", "true", "--dataset_modules",
            f"[{root / 'killer.py'}]"]
    ok(torchrun(data, root / "runs", "bf16-straight", "--vla.max_steps", "6", *bf16))
    ok(torchrun(data, root / "runs", "bf16-resumed", "--vla.max_steps", "6", "--stop_after_step", "3", *bf16))
    ok(torchrun(data, root / "runs", "bf16-resumed", "--vla.max_steps", "6", "--resume", "true", *bf16))
    ok(torchrun(data, root / "runs", "fp32-six", "--vla.max_steps", "6", "--dataset_modules",
                f"[{root / 'killer.py'}]"))
    a, b = metrics(root / "runs" / "bf16-straight"), metrics(root / "runs" / "bf16-resumed")
    assert [r["step"] for r in b] == list(range(1, 7)) and all(r["samples"] == 16 for r in b)
    np.testing.assert_allclose([r["loss"] for r in b], [r["loss"] for r in a], rtol=0, atol=1e-6)
    fp32 = [r["loss"] for r in metrics(root / "runs" / "fp32-six")]
    np.testing.assert_allclose([r["loss"] for r in a], fp32, rtol=0, atol=0.05)
    assert [r["loss"] for r in a] != fp32


@pytest.mark.slow
@pytest.mark.parametrize(("stage", "context"), [("full", "slots"), ("lora", "slots"), ("full", "prefix")])
def test_the_flow_head_resumes_exactly_on_two_ranks(stage, context, mix, rng) -> None:
    """The flow-matching head (2-step chunks) on the mixture with accumulation 2, full and LoRA, on the slots or
    the prefix: 3 steps + resume == 6 straight (its noise and times are drawn per step from the seed), and the
    export acts with [K, D] chunks."""
    data, root = mix
    stage_id = stage if context == "slots" else f"{stage}-{context}"
    head = ["--vla.action_head", "flow", "--vla.action_chunk", "2", "--vla.flow_steps", "5", "--vla.stage", stage,
            "--vla.lora_rank", "4", "--vla.flow_context", context, "--dataset_modules", f"[{root / 'killer.py'}]"]
    ok(torchrun(data, root / "runs", f"flow-{stage_id}-straight", "--vla.max_steps", "6", *head))
    ok(torchrun(data, root / "runs", f"flow-{stage_id}-resumed", "--vla.max_steps", "6", "--stop_after_step", "3", *head))
    ok(torchrun(data, root / "runs", f"flow-{stage_id}-resumed", "--vla.max_steps", "6", "--resume", "true", *head))
    a, b = metrics(root / "runs" / f"flow-{stage_id}-straight"), metrics(root / "runs" / f"flow-{stage_id}-resumed")
    assert [r["step"] for r in b] == list(range(1, 7)) and all(r["samples"] == 16 for r in b)
    np.testing.assert_allclose([r["loss"] for r in b], [r["loss"] for r in a], rtol=0, atol=1e-6)
    assert a[-1]["loss"] < a[0]["loss"]
    from prismatic.models.checkpoint import load_checkpoint
    from prismatic.vla.prompting import vla_prompt

    model, processor = load_checkpoint(root / "runs" / f"flow-{stage_id}-straight" / "hf", dtype=torch.float32)
    assert model.config.action_head == "flow" and model.action_head.steps == 5
    assert model.config.flow_context == model.action_head.context == context
    image = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    action = model.predict_action(**processor(vla_prompt("pick"), image), unnorm_key="bridge_orig")
    assert action.shape == (2, 7) and np.isfinite(action).all()


@pytest.mark.slow
@pytest.mark.parametrize("stage", ["full"])
def test_the_fast_head_resumes_exactly_on_two_ranks(stage, mix, rng) -> None:
    """The FAST head (2-step chunks) on the mixture with accumulation 2: rank 0 fits the tokenizer on the stream and
    the other rank reads it; 3 steps + resume (which reads the run's tokenizer, not a new fit) == 6 straight; the
    export carries the tokenizer in config.json and acts with [K, D] chunks. (LoRA with the fast head: the default
    run's tests/training/test_train_heads.py, trained, merged and exported in one process; the two-rank LoRA path
    is the tokens head's, tested above.)"""
    data, root = mix
    head = ["--vla.action_head", "fast", "--vla.action_chunk", "2", "--vla.fast_vocab_size", "256",
            "--vla.fast_fit_chunks", "64", "--vla.stage", stage, "--vla.lora_rank", "4", "--dataset_modules",
            f"[{root / 'killer.py'}]"]
    ok(torchrun(data, root / "runs", f"fast-{stage}-straight", "--vla.max_steps", "6", *head))
    ok(torchrun(data, root / "runs", f"fast-{stage}-resumed", "--vla.max_steps", "6", "--stop_after_step", "3", *head))
    fitted = root / "runs" / f"fast-{stage}-resumed" / "fast_bpe.json"
    before = (fitted.read_bytes(), fitted.stat().st_mtime_ns)
    ok(torchrun(data, root / "runs", f"fast-{stage}-resumed", "--vla.max_steps", "6", "--resume", "true", *head))
    assert (fitted.read_bytes(), fitted.stat().st_mtime_ns) == before
    a, b = metrics(root / "runs" / f"fast-{stage}-straight"), metrics(root / "runs" / f"fast-{stage}-resumed")
    assert [r["step"] for r in b] == list(range(1, 7)) and all(r["samples"] == 16 for r in b)
    assert all("bridge_orig/l1_loss" in r or "fractal20220817_data/l1_loss" in r for r in b)
    np.testing.assert_allclose([r["loss"] for r in b], [r["loss"] for r in a], rtol=0, atol=1e-6)
    from prismatic.models.checkpoint import load_checkpoint
    from prismatic.vla.fast_tokenizer import FastTokenizer
    from prismatic.vla.prompting import vla_prompt

    model, processor = load_checkpoint(root / "runs" / f"fast-{stage}-straight" / "hf", dtype=torch.float32)
    saved = FastTokenizer.load(root / "runs" / f"fast-{stage}-straight").to_dict()
    assert model.config.action_head == "fast" and model.config.fast_tokenizer == saved
    image = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    action = model.predict_action(**processor(vla_prompt("pick"), image), unnorm_key="bridge_orig")
    assert action.shape == (2, 7) and np.isfinite(action).all()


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


@pytest.mark.slow
def test_wandb_offline_run_holds_every_logged_key_from_rank_0_only(mix, tmp_path) -> None:
    """wandb on, in its offline mode, under two ranks (every other test runs with --wandb false): one run is written
    (rank 0's), in $WANDB_DIR; its history holds every key and value of metrics.jsonl, the per-dataset ones included,
    step for step; its config is the run config (run_config.json)."""
    from wandb_records import read_run

    data, _ = mix
    wandb_dir = tmp_path / "wandb_dir"
    wandb_dir.mkdir()
    ok(torchrun(data, tmp_path / "runs", "wandb-offline", "--vla.max_steps", "4", "--save_interval", "100",
                "--wandb", "true", env={"WANDB_MODE": "offline", "WANDB_DIR": str(wandb_dir), "WANDB_SILENT": "true"}))
    run_dir = tmp_path / "runs" / "wandb-offline"
    offline = sorted(wandb_dir.glob("wandb/offline-run-*"))
    assert len(offline) == 1, offline  # only rank 0 logs
    assert not list(run_dir.glob("**/offline-run-*"))  # and where WANDB_DIR says, not in the run dir
    (log,) = offline[0].glob("run-*.wandb")
    run = read_run(log)
    assert run["run_id"] == "wandb-offline"

    rows = metrics(run_dir)
    assert [r["step"] for r in rows] == [1, 2, 3, 4]
    logged = {int(h["_step"]): {k: v for k, v in h.items() if not k.startswith("_")} for h in run["history"]}
    assert sorted(logged) == [1, 2, 3, 4]
    keys = {k for r in rows for k in r}
    assert {k for k in keys if k.startswith(("bridge_orig/", "fractal20220817_data/"))}  # per-dataset metrics
    assert keys <= {k for h in logged.values() for k in h}
    for r in rows:
        assert logged[r["step"]] == pytest.approx(r), r["step"]

    config = {k: v for k, v in run["config"].items() if not k.startswith("_")}
    assert config == json.loads((run_dir / "run_config.json").read_text())
