"""Every action head trains with the same trainer and exports to the released layout: chunk shapes through data,
training, export and ``predict_action``; a tiny ``l1`` model memorizes a tiny dataset."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from prismatic.conf.vla import VLAConfig
from prismatic.training.train import TrainConfig, train
from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets
from prismatic.vla.prompting import vla_prompt
from tiny_models import random_image

CHUNK = 2


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("heads")
    write_tiny_datasets(out, episodes=4, steps=8, size=64, seed=0)
    return out


def cfg(data: Path, runs: Path, run_id: str, **vla) -> TrainConfig:
    return TrainConfig(vla=dataclasses.replace(VLAConfig.named("tiny+mx-tiny-bridge"), **vla), data_root_dir=data,
                       run_root_dir=runs, run_id=run_id, wandb=False, data_threads=1, save_interval=1000,
                       export_dtype="fp32")


def rows(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.parametrize(("head", "stage"), [("tokens", "full"), ("fast", "full"), ("fast", "lora"),
                                             ("tokens-parallel", "full"), ("l1", "full"), ("l1", "lora")])
def test_each_head_trains_exports_and_predicts_chunks(head, stage, data, tmp_path, rng) -> None:
    from transformers import AutoModelForImageTextToText, AutoProcessor

    import prismatic  # noqa: F401

    run = train(cfg(data, tmp_path, head, action_head=head, action_chunk=CHUNK, stage=stage, lora_rank=4,
                    max_steps=3, fast_vocab_size=256, fast_fit_chunks=64))
    assert [r["step"] for r in rows(run)] == [1, 2, 3]
    assert all(np.isfinite(r["loss"]) and "l1_loss" in r and "bridge_orig/l1_loss" in r for r in rows(run))
    model = AutoModelForImageTextToText.from_pretrained(run / "hf")
    assert model.config.action_head == head and model.config.action_chunk == CHUNK
    if head == "fast":  # the tokenizer the run fitted, in the export's config.json
        from prismatic.vla.fast_tokenizer import FastTokenizer

        assert model.config.fast_tokenizer == FastTokenizer.load(run).to_dict()
    assert not any("lora" in n for n, _ in model.named_parameters())
    processor = AutoProcessor.from_pretrained(run / "hf")
    action = model.predict_action(**processor(vla_prompt("move the red square"), random_image(rng, 64)),
                                  unnorm_key="bridge_orig")
    assert action.shape == (CHUNK, 7) and np.isfinite(action).all()


@pytest.mark.slow
def test_a_tiny_l1_model_memorizes_a_tiny_dataset(tmp_path) -> None:
    write_tiny_datasets(tmp_path / "one", episodes=2, steps=6, size=64, seed=3)
    run = train(cfg(tmp_path / "one", tmp_path, "memorize", action_head="l1", action_chunk=4, max_steps=600,
                    learning_rate=1e-3))
    l1 = np.mean([r["l1_loss"] for r in rows(run)[-10:]])
    assert l1 < 0.02, l1
