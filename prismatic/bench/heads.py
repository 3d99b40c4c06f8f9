"""Inference speed of the action heads (``scripts/bench_inference.py --heads ...``): latency per query, actions per
second and LLM passes per query at each batch size, every head on the same architecture with random weights, all
timed in turn within one run (so a change in the machine's load affects them alike).

``tokens`` is the release's head and predicts one action per query (``action_dim`` LLM passes); the other heads
predict ``action_chunk`` actions per query (``tokens-parallel``, ``l1`` and ``flow``: one LLM pass for the whole
chunk; ``fast``: one pass per FAST id until EOS). With random weights ``fast`` rarely emits EOS, so it runs to its
cap of ``K x D + 1`` passes: its worst case; a trained model stops after about the ids per chunk that
``scripts/bench_fast.py`` measures on the data. The passes column counts what was timed.
Several models (the tiny one and the perf-sized one) go through the same function in one run, each in one precision
(``fp32`` or ``bf16``, :func:`prismatic.models.precision.set_precision`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Callable

import torch

from prismatic.bench.inference import bench_norm_stats, make_inputs, median_seconds

ACTION_DIM = 7


@dataclass
class HeadResult:
    model: str
    precision: str
    head: str
    action_chunk: int
    batch: int
    latency_s: float
    actions_per_s: float
    llm_passes: int

    def row(self) -> dict[str, Any]:
        return asdict(self)


def head_model(model_id: str, head: str, chunk: int, device: torch.device, seed: int) -> Any:
    """A random-weight model of ``model_id`` with ``head`` (no checkpoint, no download)."""
    from prismatic.conf.models import ModelConfig
    from prismatic.models.backbones.llm.llama2 import get_llm_spec
    from prismatic.models.materialize import build_tokenizer, build_vla, vla_config

    model_cfg = ModelConfig.named(model_id)
    tokenizer = build_tokenizer(model_cfg) if get_llm_spec(model_cfg.llm_backbone_id).tokenizer_path else None
    config = vla_config(model_cfg, bench_norm_stats(ACTION_DIM), tokenizer, action_head=head, action_chunk=chunk,
                        action_dim=ACTION_DIM if head != "tokens" else None)
    if head == "fast":
        config.fast_tokenizer = synthetic_fast_tokenizer(chunk, seed).to_dict()
    torch.manual_seed(seed)
    return build_vla(config, device=device).eval()


def synthetic_fast_tokenizer(chunk: int, seed: int) -> Any:
    """A FAST tokenizer fitted on smooth random chunks (slow sinusoids per dimension): the bench has no data."""
    import numpy as np

    from prismatic.vla.fast_tokenizer import FastTokenizer

    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, chunk)[:, None]
    chunks = [np.clip(rng.uniform(-0.6, 0.6, ACTION_DIM) + rng.uniform(0, 0.3, ACTION_DIM)
                      * np.sin(2 * np.pi * rng.uniform(0.2, 1.0, ACTION_DIM) * t), -1, 1) for _ in range(2000)]
    return FastTokenizer.train(chunks, chunk, ACTION_DIM, vocab_size=256)


def _counting_passes(model: Any) -> list[int]:
    """Record the ids each greedy decode of ``model`` produced (its LLM passes)."""
    seen: list[int] = []
    original = model.greedy_action_tokens

    def counted(*args: Any, **kwargs: Any) -> torch.Tensor:
        tokens = original(*args, **kwargs)
        seen.append(int(tokens.shape[1]))
        return tokens

    model.greedy_action_tokens = counted
    return seen


def run_heads(model_id: str, heads: list[str], chunk: int, batch_sizes: list[int], iters: int, warmup: int,
              prompt_len: int, device: torch.device, seed: int = 0, log: Callable[..., Any] = print,
              precision: str = "fp32") -> list[HeadResult]:
    """Time ``predict_action`` of each head on ``model_id`` at each batch size, the heads in turn."""
    from prismatic.models.precision import DTYPES, set_precision

    models = {head: set_precision(head_model(model_id, head, 1 if head == "tokens" else chunk, device, seed),
                                  vision=precision, llm=precision) for head in heads}
    ids, pixels = make_inputs(next(iter(models.values())).config, max(batch_sizes), prompt_len, seed + 1)
    ids, pixels = ids.to(device), pixels.to(device, DTYPES[precision])
    passes_seen = {head: _counting_passes(m) for head, m in models.items() if head == "fast"}
    results = []
    for batch in batch_sizes:
        calls = [lambda m=m: m.predict_action(input_ids=ids[:batch], pixel_values=pixels[:batch]) for m in
                 models.values()]
        for (head, model), seconds in zip(models.items(), median_seconds(calls, iters, warmup, device)):
            k = model.config.action_chunk
            passes = {"tokens": k * ACTION_DIM}.get(head, 1)
            if head in passes_seen:
                passes = max(passes_seen[head][-(iters + warmup):])
            results.append(HeadResult(model_id, precision, head, k, batch, seconds, batch * k / seconds, passes))
        log(f"# {model_id} ({precision}), batch {batch} done", flush=True)
    return results


def print_heads_table(results: list[HeadResult]) -> None:
    print("| model | precision | head | action chunk | batch | latency per query (s) | actions/s | LLM passes per query |")
    print("|---|---|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r.model} | {r.precision} | {r.head} | {r.action_chunk} | {r.batch} | {r.latency_s:.4f} | "
              f"{r.actions_per_s:.1f} | {r.llm_passes} |")
    for model in dict.fromkeys(r.model for r in results):
        for batch in sorted({r.batch for r in results if r.model == model}):
            rows = {r.head: r for r in results if r.batch == batch and r.model == model}
            if "tokens" in rows and len(rows) > 1:
                ratios = ", ".join(f"{h} {r.actions_per_s / rows['tokens'].actions_per_s:.1f}x"
                                   for h, r in rows.items() if h != "tokens")
                print(f"\n{model}, batch {batch}: actions/s relative to tokens: {ratios}")
