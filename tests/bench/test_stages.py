"""The stage benchmark: variants parse, every stage is timed, fp32 agrees with itself, the table prints."""

from __future__ import annotations

import pytest
import torch

from prismatic.bench.stages import print_stages_table, run_stages
from prismatic.models.precision import PrecisionVariant


def test_variant_names_round_trip_and_bad_ones_fail() -> None:
    assert PrecisionVariant.parse("bf16/fp32+compile") == PrecisionVariant("bf16", "fp32", True)
    assert PrecisionVariant.parse("bf16").name == "bf16" and PrecisionVariant.parse("bf16/fp32").name == "bf16/fp32"
    assert PrecisionVariant.parse("w8a8/bf16+compile") == PrecisionVariant("w8a8", "bf16", True)
    with pytest.raises(ValueError, match="int3"):
        PrecisionVariant.parse("int3")
    with pytest.raises(ValueError, match=r"\+compile"):
        PrecisionVariant.parse("fp32+fast")


def test_stages_are_timed_for_each_variant(capsys) -> None:
    rows = run_stages("tiny-dinosiglip+tiny-llama", ["fp32", "bf16/fp32"], [1, 2], iters=1, warmup=0,
                      prompt_len=8, device=torch.device("cpu"), log=lambda *a, **k: None)
    assert [(r.variant, r.batch) for r in rows] == [("fp32", 1), ("bf16/fp32", 1), ("fp32", 2), ("bf16/fp32", 2)]
    for r in rows:
        assert r.vision_s > 0 and r.projector_s > 0 and r.prefill_s > 0 and r.predict_s > 0
        assert r.actions_per_s == pytest.approx(r.batch / r.predict_s)
    assert all(r.agreement == 1.0 for r in rows if r.variant == "fp32")
    print_stages_table(rows, baseline="fp32")
    assert "| bf16/fp32 | 2 |" in capsys.readouterr().out
