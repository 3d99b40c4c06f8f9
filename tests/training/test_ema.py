"""The moving average of the weights: its arithmetic, its place in the training loop, its checkpoint and export."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch
import torch.nn as nn

from checkpoint_files import load_dcp
from prismatic.conf.vla import VLAConfig
from prismatic.training.ema import WeightEMA, ema_decay_at
from prismatic.training.runs import averaged_names, export_run
from prismatic.training.train import TrainConfig, train
from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets

DECAY = 0.8


def test_decay_warms_up_then_holds() -> None:
    assert ema_decay_at(0.999, 1) == pytest.approx(2 / 11)
    assert ema_decay_at(0.999, 10) == pytest.approx(11 / 20)
    assert ema_decay_at(0.5, 10) == 0.5
    assert ema_decay_at(0.999, 100_000) == 0.999


def test_shadows_follow_the_formula_and_skip_frozen_parameters() -> None:
    model = nn.Sequential(nn.Linear(2, 2), nn.Linear(2, 1))
    model[1].weight.requires_grad_(False)
    ema = WeightEMA(model, decay=0.5)
    assert set(ema.state_dict()) == {"0.weight", "0.bias", "1.bias"}
    start = model[0].weight.detach().clone()
    expected = start.clone()
    for step, value in enumerate((1.0, -2.0, 4.0), start=1):
        with torch.no_grad():
            model[0].weight.fill_(value)
        ema.update(step)
        d = ema_decay_at(0.5, step)
        expected = d * expected + (1 - d) * value
        torch.testing.assert_close(ema.state_dict()["0.weight"], expected, rtol=0, atol=1e-6)
    assert not torch.equal(ema.state_dict()["0.weight"], model[0].weight)  # a copy, not the parameter


def test_bad_decay_is_refused() -> None:
    for decay in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match="EMA decay must be in"):
            WeightEMA(nn.Linear(2, 2), decay)


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ema-data")
    write_tiny_datasets(out, episodes=6, steps=8, size=64, seed=0)
    return out


def cfg(data: Path, runs: Path, run_id: str, steps: int, **train_overrides) -> TrainConfig:
    vla = dataclasses.replace(VLAConfig.named("tiny+mx-tiny-bridge"), max_steps=steps, ema_decay=DECAY)
    base = TrainConfig(vla=vla, data_root_dir=data, run_root_dir=runs, run_id=run_id, wandb=False, data_threads=1,
                       save_interval=1, keep_last_checkpoints=10, export_at_end=False)
    return dataclasses.replace(base, **train_overrides)


@pytest.fixture(scope="module")
def run(data, tmp_path_factory) -> Path:
    return train(cfg(data, tmp_path_factory.mktemp("ema-runs"), "ema", 5))


def step_dir(run: Path, step: int) -> Path:
    return run / "checkpoints" / f"step-{step:07d}"


def test_the_trainer_averages_after_each_optimizer_step(run) -> None:
    """Every saved step: ema_t = d_t ema_(t-1) + (1 - d_t) weights_t, over every trainable parameter."""
    steps = [load_dcp(step_dir(run, t)) for t in range(1, 6)]
    names = {k[len("ema."):] for k in steps[0] if k.startswith("ema.")}
    assert names and names == averaged_names(step_dir(run, 1))
    assert all(f"model.{n}" in steps[0] for n in names)
    moved = 0
    for t in range(2, 6):
        d = ema_decay_at(DECAY, t)
        for n in names:
            expected = d * steps[t - 2][f"ema.{n}"] + (1 - d) * steps[t - 1][f"model.{n}"]
            torch.testing.assert_close(steps[t - 1][f"ema.{n}"], expected, rtol=0, atol=1e-6)
        moved += sum(not torch.equal(steps[t - 1][f"ema.{n}"], steps[t - 1][f"model.{n}"]) for n in names)
    assert moved > 0.9 * 4 * len(names)  # the average is not the weights
    assert json.loads((step_dir(run, 5) / "trainer_state.json").read_text())["ema_decay"] == DECAY


def test_resume_restores_the_average_exactly(run, data, tmp_path) -> None:
    train(cfg(data, tmp_path, "resumed", 3))
    resumed = train(cfg(data, tmp_path, "resumed", 5, resume=True))
    a, b = load_dcp(step_dir(run, 5)), load_dcp(step_dir(resumed, 5))
    ema = [k for k in a if k.startswith("ema.")]
    assert ema and set(ema) == {k for k in b if k.startswith("ema.")}
    for k in ema:
        torch.testing.assert_close(b[k], a[k], rtol=0, atol=1e-6)


def test_export_holds_the_average_unless_asked_for_the_last_weights(run, tmp_path) -> None:
    from prismatic.models.checkpoint import load_checkpoint

    saved = load_dcp(step_dir(run, 5))
    averaged, _ = load_checkpoint(export_run(run, tmp_path / "auto", dtype="fp32"), dtype=torch.float32)
    last, _ = load_checkpoint(export_run(run, tmp_path / "last", dtype="fp32", weights="last"), dtype=torch.float32)
    params_a, params_l = dict(averaged.named_parameters()), dict(last.named_parameters())
    names = averaged_names(step_dir(run, 5))
    assert names and names < set(params_a)  # the frozen, unused tower blocks have no average
    for name, tensor in params_a.items():
        if name in names:
            assert torch.equal(tensor, saved[f"ema.{name}"]), name
            assert torch.equal(params_l[name], saved[f"model.{name}"]), name
        else:  # not averaged: the run's own, in both
            assert torch.equal(tensor, params_l[name]), name
    for name, buf in averaged.named_buffers():
        assert torch.equal(buf, dict(last.named_buffers())[name]), name


def dcp_bytes(step: Path) -> int:
    return sum(p.stat().st_size for p in (step / "dcp").glob("*.distcp"))


def test_a_run_without_an_average_exports_its_last_weights_and_refuses_to_export_one(run, data, tmp_path) -> None:
    from prismatic.bench.memory import analyze, ema_bytes

    plain = cfg(data, tmp_path, "plain", 1)
    plain_run = train(dataclasses.replace(plain, vla=dataclasses.replace(plain.vla, ema_decay=None)))
    assert averaged_names(step_dir(plain_run, 1)) == set()
    # the average adds one fp32 copy of the trainable parameters to a checkpoint, as bench_memory.py counts it,
    # plus DCP's serialization header of each tensor (about 1.5 kB here, nothing at the 7B's sizes)
    added = dcp_bytes(step_dir(run, 1)) - dcp_bytes(step_dir(plain_run, 1))
    headers = added - ema_bytes(analyze("tiny-dinosiglip+tiny-llama"))
    assert 0 <= headers < 2048 * len(averaged_names(step_dir(run, 1))), added
    with pytest.raises(ValueError, match="holds no moving average.*--weights last"):
        export_run(plain_run, tmp_path / "out", weights="ema")
    assert not (tmp_path / "out").exists()
    export_run(plain_run, tmp_path / "out")  # auto: the last weights
    assert (tmp_path / "out" / "config.json").is_file()


def test_lora_averages_the_adapters_and_the_export_merges_the_average(data, tmp_path) -> None:
    """Under LoRA only the adapters have an average; the merged export's weight is base + scale * B_ema A_ema."""
    from prismatic.models.checkpoint import load_checkpoint

    vla = dataclasses.replace(VLAConfig.named("tiny+lora-tiny-bridge"), max_steps=4, ema_decay=DECAY)
    run = train(TrainConfig(vla=vla, data_root_dir=data, run_root_dir=tmp_path, run_id="lora", wandb=False,
                            data_threads=1, save_interval=4, export_at_end=False))
    names = averaged_names(step_dir(run, 4))
    assert names and all("lora_" in n for n in names)
    saved = load_dcp(step_dir(run, 4))
    averaged, _ = load_checkpoint(export_run(run, tmp_path / "auto", dtype="fp32"), dtype=torch.float32)
    last, _ = load_checkpoint(export_run(run, tmp_path / "last", dtype="fp32", weights="last"), dtype=torch.float32)
    scale = min(vla.lora_rank, 16) / vla.lora_rank
    merged = 0
    for a_name in sorted(n for n in names if ".lora_A." in n):
        b_name = a_name.replace(".lora_A.", ".lora_B.")
        target = a_name.split(".lora_A.")[0].removeprefix("base_model.model.") + ".weight"
        delta = scale * (saved[f"ema.{b_name}"] @ saved[f"ema.{a_name}"]
                         - saved[f"model.{b_name}"] @ saved[f"model.{a_name}"])
        got = averaged.state_dict()[target] - last.state_dict()[target]
        torch.testing.assert_close(got, delta, rtol=0, atol=1e-5)
        merged += int(delta.abs().max() > 1e-6)
    assert merged > 0  # the averaged adapters moved the merged weights
