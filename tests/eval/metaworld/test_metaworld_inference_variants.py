"""Success of one checkpoint under several inference variants, on the same goals: the same variant twice gives the
same episodes (so differences between variants are the variants'), bf16 runs, names are checked up front."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from tiny_models import make_tiny_vla, tiny_norm_stats

from prismatic.eval.metaworld.inference_variants import evaluate_inference_variants, format_variants_table

TASKS = ["drawer-open-v3"]


@pytest.fixture(scope="module")
def metaworld_checkpoint(tmp_path_factory) -> Path:
    from prismatic.models.checkpoint import save_checkpoint

    model, processor = make_tiny_vla(tiny_norm_stats(4, "metaworld_mt"))
    return save_checkpoint(model, processor, tmp_path_factory.mktemp("mw") / "hf")


def test_variants_on_the_same_goals(metaworld_checkpoint: Path, tmp_path: Path) -> None:
    rows = evaluate_inference_variants(metaworld_checkpoint, ["fp32", "bf16", "fp32"], TASKS, 2, seed=0,
                                       max_steps=6, json_path=tmp_path / "rows.json", log=lambda *_: None)
    assert json.loads((tmp_path / "rows.json").read_text()) == rows
    assert [r["variant"] for r in rows] == ["fp32", "bf16", "fp32"]
    assert rows[0]["returns"] == rows[2]["returns"] and rows[0]["tasks"] == rows[2]["tasks"]
    assert len(rows[1]["returns"]["drawer-open-v3"]) == 2
    assert all(set(r["tasks"]) == set(TASKS) and r["eval_seconds"] > 0 for r in rows)
    table = format_variants_table(rows)
    assert "| bf16 | " in table and "vs fp32 (points)" in table


def test_a_bad_variant_fails_before_any_episode(metaworld_checkpoint: Path) -> None:
    with pytest.raises(ValueError, match="int3"):
        evaluate_inference_variants(metaworld_checkpoint, ["fp32", "int3"], TASKS, 1, seed=0, log=lambda *_: None)


def test_variants_run_on_the_gpu_when_there_is_one_but_w8a8(monkeypatch) -> None:
    import torch

    from prismatic.eval.metaworld.inference_variants import variant_device
    from prismatic.models.precision import PrecisionVariant

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    names = ("fp32", "bf16+compile", "bf16/fp32", "w8a8", "bf16/w8a8")
    assert [variant_device(PrecisionVariant.parse(v)) for v in names] == ["cuda", "cuda", "cuda", "cpu", "cpu"]
    assert variant_device(PrecisionVariant.parse("bf16"), "cpu") == "cpu"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert variant_device(PrecisionVariant.parse("bf16")) == "cpu"
