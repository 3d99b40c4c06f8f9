"""The memory arithmetic of ``scripts/bench_memory.py``: counts in the trainer's dtypes, the formulas, the 7B report,
and (slow) one measurement of the tiny check."""

from __future__ import annotations

import pytest

from prismatic.bench import memory, memory_check

TINY = "tiny-dinosiglip+tiny-llama"


def test_counts_follow_the_trainers_dtypes() -> None:
    fp32 = memory.analyze(TINY, "full", frozen_dtype="fp32")
    assert fp32.trainable + fp32.frozen == fp32.total and fp32.frozen == fp32.unused > 0
    assert fp32.state_bytes == 4 * fp32.total
    assert fp32.vision + fp32.projector + fp32.llm == fp32.total
    bf16 = memory.analyze(TINY, "full", frozen_dtype="bf16")
    assert bf16.state_bytes == 4 * bf16.trainable + 2 * bf16.frozen
    assert memory.checkpoint_bytes(bf16) == bf16.state_bytes + 8 * bf16.trainable + 4 * bf16.trainable_tensors
    lora = memory.analyze(TINY, "lora", 32)
    assert 0 < lora.trainable < lora.adapters and lora.base == fp32.total
    assert memory.checkpoint_bytes(lora, adapters_only=True) == 12 * lora.trainable + 4 * lora.trainable_tensors
    # the release's bf16 pages stay mapped as loaded (no host upcast); only the new fp32 adapters are allocated
    assert memory.rank0_startup(bf16, "release-bf16")["file"] == 2 * bf16.base
    assert memory.rank0_startup(bf16, "release-bf16")["anon"] == 0
    assert memory.rank0_startup(lora, "release-bf16")["anon"] == 4 * lora.adapters


def test_step_memory_shrinks_with_ranks_and_accumulation_costs_unsharded_gradients() -> None:
    a = memory.analyze(TINY, "full")
    one, eight = memory.device_step(a, 1, 8, 104), memory.device_step(a, 8, 8, 104)
    assert eight["state"] == pytest.approx(one["state"] / 8)
    assert memory.device_step(a, 8, 8, 104, accumulation=2)["accumulation"] == pytest.approx(4 * a.trainable * 7 / 8)
    act = memory.activations(a, 8, 104)
    assert act["peak"] == act["vision"] + act["projector"] + act["checkpoints"] + max(act["loss"], act["recompute"])


def test_the_7b_report_has_every_phase() -> None:
    text = memory.report()
    assert "total 7,541,237,184" in text
    for phase in ("start-up, fine-tuning from the bf16 release", "start-up, pretraining", "**step: peak**", "save",
                  "resume", "export", "start-up from the bf16 release", "save (adapters only)"):
        assert f"| {phase}" in text, phase
    assert "| 15.0 ((16T+2F)/W) |" in text  # 8 ranks: 16 bytes per trainable parameter / 8
    assert "| 1 | 120.1 |" in text and "| 64 | 1.9 |" in text


@pytest.mark.slow
def test_the_fp32_start_up_of_the_wide_tiny_model_measures_as_predicted(tmp_path) -> None:
    a = memory.analyze("tiny-wide", "full", frozen_dtype="fp32")
    got = memory_check.run_child({"kind": "rank0", "model": "tiny-wide", "lora_rank": 32, "checkpoint": "",
                            "case": "fp32-build", "stage": "full", "frozen_dtype": "fp32"})
    assert got["anon"] == pytest.approx(a.state_bytes, rel=0.05)
