"""The trainer's QLoRA path on the CPU (bitsandbytes' CPU backend stands in for CUDA): the 4-bit model is not
sharded by FSDP, keeps the experiment's head and chunk, trains, saves its adapters and exports."""

from __future__ import annotations

import dataclasses
import json

import torch

from prismatic.conf.vla import VLAConfig
from prismatic.training import train as train_module
from prismatic.training.model_init import quantized_lora_model
from prismatic.training.train import TrainConfig, train
from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets


def test_qlora_trains_unsharded_with_the_experiments_head(tiny_vla_dir, tmp_path, monkeypatch) -> None:
    built = []

    def on_the_cpu(vla, checkpoint, world_size, device):
        assert world_size == 1
        model, processor = quantized_lora_model(vla, checkpoint, device)
        built.append(model)
        return model, processor

    monkeypatch.setattr(train_module, "build_quantized_model", on_the_cpu)
    write_tiny_datasets(tmp_path / "data", episodes=4, steps=8, size=64, seed=0)
    vla = dataclasses.replace(VLAConfig.named("tiny+lora-tiny-bridge"), quantize_4bit=True, action_head="l1",
                              action_chunk=2, max_steps=2)
    run = train(TrainConfig(vla=vla, data_root_dir=tmp_path / "data", run_root_dir=tmp_path / "runs", run_id="qlora",
                            pretrained_checkpoint=tiny_vla_dir, wandb=False, data_threads=1, save_interval=2,
                            export_dtype="fp32"))
    (model,) = built
    assert not any(type(p).__name__ == "DTensor" or hasattr(p, "to_local") for p in model.parameters())
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2] and all(torch.isfinite(torch.tensor(r["loss"])) for r in rows)
    assert "l1_loss" in rows[-1]
    config = json.loads((run / "hf" / "config.json").read_text())
    assert (config["action_head"], config["action_chunk"]) == ("l1", 2)
