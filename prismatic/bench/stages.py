"""Where a query's time goes (``scripts/bench_inference.py --stages``): per precision variant x eager / compiled x
batch size, the latency of the vision towers, the projector, the LLM prefill, one decode step and the whole
``predict_action``, actions per second, peak memory and token agreement with fp32 eager on fixed inputs.

A variant (:class:`~prismatic.models.precision.PrecisionVariant`) is ``PRECISION[/LLM_PRECISION][+compile]``:
``fp32``, ``bf16``, ``bf16/fp32`` (bf16 towers and projector in front of an fp32 LLM), ``w8a8`` (int8 linear layers with dynamically quantized inputs, CPU), ``bf16+compile``
(:mod:`prismatic.models.decoding`'s compiled towers and decode step). Every variant is the same random-weight model
(fp32 eager the model itself, the others copies), and every timing is a median over calls made in turn with the
other variants' (so a change in the machine's load affects them alike). Compilation happens in the warm-up calls and
is reported separately (``compile_s``).
"""

from __future__ import annotations

import copy
import time
from dataclasses import asdict, dataclass
from typing import Any, Callable

import torch

from prismatic.bench.heads import head_model
from prismatic.bench.inference import make_inputs, median_seconds, peak_memory, reset_peak_memory
from prismatic.models.precision import PrecisionVariant, set_precision


@dataclass
class StageResult:
    variant: str
    batch: int
    vision_s: float
    projector_s: float
    prefill_s: float
    decode_step_s: float
    predict_s: float
    actions_per_s: float
    peak_mib: float
    agreement: float
    compile_s: float

    def row(self) -> dict[str, Any]:
        return asdict(self)


def stage_calls(model: Any, ids: torch.Tensor, pixels: torch.Tensor, compiled: bool
                ) -> dict[str, Callable[[], Any]]:
    """Closures that run one stage each on ``ids`` / ``pixels`` (the same work ``predict_action`` does); the
    prefill is the LLM's pass over ``[BOS, patches, prompt]`` alone, its input embeddings computed beforehand."""
    from transformers.cache_utils import DynamicCache

    from prismatic.models.sequence import splice_patches

    decoder = model.compiled_decoder() if compiled else None
    vision = decoder.vision if decoder else model.vision_backbone
    pixels = pixels.to(model.vision_dtype)
    proj_dtype = model.projector_dtype
    with torch.inference_mode():
        patches = vision(pixels)
        projected = model.projector(patches.to(proj_dtype))
        text = model.get_input_embeddings()(ids)
        after = torch.zeros(ids.shape[0], dtype=torch.long, device=ids.device)
        embeds = splice_patches(text, projected.to(text.dtype), after)
        mask = torch.ones(embeds.shape[:2], dtype=torch.long, device=ids.device)

    def prefill() -> Any:
        return model.language_model(inputs_embeds=embeds, attention_mask=mask, use_cache=True, logits_to_keep=1,
                                    cache=DynamicCache(config=model.config.text_config))

    return {
        "vision": lambda: vision(pixels),
        "projector": lambda: model.projector(patches.to(proj_dtype)),
        "prefill": prefill,
        "predict": lambda: model.predict_action(input_ids=ids, pixel_values=pixels, compile=compiled),
    }


def decode_step_seconds(model: Any, ids: torch.Tensor, pixels: torch.Tensor, compiled: bool, iters: int,
                        sync: Callable[[], Any] = lambda: None) -> float:
    """One decode step: the difference of greedy decoding ``1 + 8 * iters`` tokens and 1 token, over ``8 * iters``
    (best of 3 each, so that the prefill's cost cancels; ``sync`` waits for a GPU). Enough steps that the difference
    stands above the prefill's run-to-run noise, which at fp32 is larger than a few steps."""
    aligned, mask = model._left_align(ids, None)
    pv = pixels.to(model.vision_dtype)
    decoder = model.compiled_decoder() if compiled else None

    def decode(n: int) -> float:
        sync()
        start = time.perf_counter()
        if decoder is None:
            model.greedy_action_tokens(aligned, mask, pv, n)
        else:
            with model.vision_runner(decoder.vision):
                decoder.tokens(aligned, mask, pv, n)
        sync()
        return time.perf_counter() - start

    n = 1 + 8 * iters
    decode(n), decode(1)  # a compiled decoder compiles these cache lengths here
    return max(0.0, (min(decode(n) for _ in range(3)) - min(decode(1) for _ in range(3))) / (n - 1))


def run_stages(model_id: str, variants: list[str], batch_sizes: list[int], iters: int, warmup: int, prompt_len: int,
               device: torch.device, seed: int = 0, log: Callable[..., Any] = print) -> list[StageResult]:
    parsed = [PrecisionVariant.parse(v) for v in variants]
    base = head_model(model_id, "tokens", 1, device, seed)
    models = {}
    for v in parsed:  # fp32 eager is the base itself: one full-size fp32 copy fewer in memory
        plain = (v.vision, v.llm, v.compiled) == ("fp32", "fp32", False) and base not in models.values()
        models[v.name] = base if plain else set_precision(copy.deepcopy(base), vision=v.vision, llm=v.llm)
    ids_all, pixels_all = make_inputs(base.config, max(batch_sizes), prompt_len, seed + 1)
    reference = {b: base.predict_action(input_ids=ids_all[:b], pixel_values=pixels_all[:b]) for b in batch_sizes}
    results = []
    for batch in batch_sizes:
        ids, pixels = ids_all[:batch].to(device), pixels_all[:batch].to(device)
        compile_s, calls = {}, {}
        for v in parsed:
            start = time.perf_counter()
            calls[v.name] = stage_calls(models[v.name], ids, pixels, v.compiled)
            calls[v.name]["predict"]()  # compiles (compiled variants) before anything is timed
            compile_s[v.name] = time.perf_counter() - start if v.compiled else 0.0
        timed = {}
        with torch.inference_mode():
            for stage in ("vision", "projector", "prefill", "predict"):
                names = list(calls)
                for n, sec in zip(names, median_seconds([calls[n][stage] for n in names], iters, warmup, device)):
                    timed[(n, stage)] = sec
        for v in parsed:
            model = models[v.name]
            timed[(v.name, "decode_step")] = decode_step_seconds(model, ids, pixels, v.compiled, iters)
            reset_peak_memory(device)
            actions = model.predict_action(input_ids=ids, pixel_values=pixels, compile=v.compiled)
            agree = float((torch.as_tensor(actions) == torch.as_tensor(reference[batch])).float().mean())
            predict_s = timed[(v.name, "predict")]
            results.append(StageResult(v.name, batch, timed[(v.name, "vision")], timed[(v.name, "projector")],
                                       timed[(v.name, "prefill")], timed[(v.name, "decode_step")], predict_s,
                                       batch / predict_s, peak_memory(device) / 2**20, agree, compile_s[v.name]))
        log(f"# batch {batch} done", flush=True)
    return results


def print_stages_table(results: list[StageResult], baseline: str) -> None:
    print("| variant | batch | vision ms | projector ms | prefill ms | decode step ms | predict_action ms | "
          "actions/s | vs " + baseline + " | peak RSS MiB | token agreement vs fp32 | compile s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    base = {r.batch: r for r in results if r.variant == baseline}
    for r in results:
        ratio = f"{r.actions_per_s / base[r.batch].actions_per_s:.2f}x" if r.batch in base else "-"
        print(f"| {r.variant} | {r.batch} | {1e3 * r.vision_s:.1f} | {1e3 * r.projector_s:.1f} | "
              f"{1e3 * r.prefill_s:.1f} | {1e3 * r.decode_step_s:.2f} | {1e3 * r.predict_s:.1f} | "
              f"{r.actions_per_s:.2f} | {ratio} | {r.peak_mib:,.0f} | {r.agreement:.3f} | {r.compile_s:.0f} |")
