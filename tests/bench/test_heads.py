"""The heads benchmark: one row per model x head x batch with the fields other tools read, and LLM passes that
match each head's decoding (a tokens query runs one pass per action dimension, a chunked head one per chunk)."""

from __future__ import annotations

import json

import pytest
import torch

from prismatic.bench.heads import print_heads_table, run_heads

TINY = "tiny-dinosiglip+tiny-llama"


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_every_head_is_timed_at_every_batch(precision: str, capsys) -> None:
    rows = run_heads(TINY, ["tokens", "l1"], 4, [1, 2], iters=1, warmup=0, prompt_len=8, device=torch.device("cpu"),
                     log=lambda *a, **k: None, precision=precision)
    assert [(r.head, r.batch) for r in rows] == [("tokens", 1), ("l1", 1), ("tokens", 2), ("l1", 2)]
    for r in rows:
        assert (r.model, r.precision) == (TINY, precision) and r.latency_s > 0
        assert (r.action_chunk, r.llm_passes) == ((1, 7) if r.head == "tokens" else (4, 1))
        assert r.actions_per_s == pytest.approx(r.batch * r.action_chunk / r.latency_s)
        assert {"head", "action_chunk", "batch", "latency_s", "actions_per_s", "llm_passes"} <= set(r.row())
    json.dumps([r.row() for r in rows])
    print_heads_table(rows)
    out = capsys.readouterr().out
    assert f"| {TINY} | {precision} | l1 | 4 | 2 |" in out and f"{TINY}, batch 2: actions/s relative to tokens" in out



def test_the_fast_head_counts_the_passes_it_ran() -> None:
    """FAST decodes one id per pass until EOS, capped at K x D + 1: the row counts the passes of the timed calls."""
    rows = run_heads(TINY, ["fast"], 4, [1], iters=1, warmup=0, prompt_len=8, device=torch.device("cpu"),
                     log=lambda *a, **k: None)
    assert [(r.head, r.action_chunk) for r in rows] == [("fast", 4)]
    assert 1 <= rows[0].llm_passes <= 4 * 7 + 1
