"""The GPU check's parts on the 7B-shaped OpenVLA with random weights (the driver: :mod:`prismatic.bench.gpu_check`).

Each part is a generator of :class:`~prismatic.bench.gpu_check.Row`: a row is handed to the driver as soon as it is
measured, so a part stopped by the time limit keeps its finished rows.

- ``lora``: LoRA r=32 training steps through the trainer's FSDP2 wrap (a world of one): bf16 frozen base, fp32
  adapters, activation checkpointing, AdamW + clipping; step time, peak memory and MFU (model FLOPs: forward plus
  the input-gradient backward of the frozen base, recomputation not counted, over the card's dense bf16 peak).
- ``fsdp`` (not in the default run): a full fine-tuning step, the LLM cut to the layers that fit.
- ``inference``: ``predict_action`` in bf16 at batch 1 and 8: the greedy loop, HF ``generate`` and the static
  cache, in actions/s beside the bandwidth limit of the decode steps (LLM weights / measured copy bandwidth).
- ``quantized``: the LLM's linear layers in bitsandbytes int8 (LLM.int8) and NF4, batch 1.
- ``compiled``: ``predict_action(compile=True)`` at batch 1 only, one prompt length, so it compiles once.
"""

from __future__ import annotations

import gc
import os
import statistics
import time
from typing import Any, Callable, Iterator

import torch

from prismatic.bench import memory
from prismatic.bench.gpu_check_rows import NotRun, Row, Settings, error_text, is_out_of_memory

LOSS_TOKENS = 8  # 7 action tokens + EOS
PROMPT_TOKENS = 24
#: dense bf16 tensor-core peaks (FLOP/s, no sparsity) by a substring of ``torch.cuda.get_device_name``, most
#: specific first; a card not listed gets no MFU
BF16_PEAK = (("H200", 989e12), ("H100 PCIe", 756e12), ("H100 NVL", 835e12), ("H100", 989e12), ("H800", 989e12),
             ("A100", 312e12), ("L40S", 362e12))


# === Device helpers ===
def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def reset_peak(device: torch.device) -> None:
    gc.collect()
    if device.type == "cuda":
        torch.cuda.empty_cache()
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)
    else:
        from prismatic.bench.inference import reset_peak_memory

        reset_peak_memory(device)


def peak_bytes(device: torch.device) -> int:
    from prismatic.bench.inference import peak_memory

    return peak_memory(device)


def card_bytes(device: torch.device) -> int:
    if device.type == "cuda":
        return torch.cuda.get_device_properties(device).total_memory
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def bf16_peak_flops(device: torch.device) -> float | None:
    if device.type != "cuda":
        return None
    name = torch.cuda.get_device_name(device)
    return next((flops for key, flops in BF16_PEAK if key in name), None)


# === The model and its inputs ===
def shrunk_config(model_id: str, llm_layers: int | None = None) -> Any:
    config = memory.named_config(model_id)
    if llm_layers is not None:
        config.text_config.num_hidden_layers = llm_layers
    return config


@torch.no_grad()
def fill_random(model: torch.nn.Module, std: float = 0.02) -> None:
    """Cheap random weights for every parameter (sharded ones through their local shard)."""
    for p in model.parameters():
        (p.to_local() if hasattr(p, "to_local") else p).normal_(0.0, std)


def random_model(config: Any, stage: str, lora_rank: int, device: torch.device, shard: bool) -> torch.nn.Module:
    """The trainer's start-up without weights: a staged ``meta`` skeleton (trainable fp32, frozen bf16), wrapped
    with ``FSDPStrategy`` (full-shard, bf16 mixed precision, fp32 reduction, activation checkpointing) when
    ``shard``, allocated with ``to_empty``, RoPE recomputed, filled with ``normal_(std=0.02)``."""
    from prismatic.training.fsdp import FSDPStrategy
    from prismatic.training.model_init import reset_nonpersistent_buffers

    model = memory.staged_model(config, stage, lora_rank, torch.bfloat16)
    if shard:
        # FSDP2 on the CPU too (a one-process CPU run would train the plain module): the check's CPU mode runs
        # the GPU's code path
        model = FSDPStrategy("fsdp-full-shard", True, True, True, fsdp_at_world_size_1=True).shard(model, device, 1)
    model.to_empty(device=device)
    reset_nonpersistent_buffers(model, device)
    fill_random(model)
    return model


def inference_model(config: Any, device: torch.device) -> Any:
    """The bf16 model for ``predict_action``, random weights, the bench's statistics."""
    from prismatic.bench.inference import bench_norm_stats
    from prismatic.models.materialize import build_vla
    from prismatic.training.model_init import reset_nonpersistent_buffers

    config.norm_stats = bench_norm_stats()
    model = build_vla(config, device="meta").to(torch.bfloat16)
    model.to_empty(device=device)
    reset_nonpersistent_buffers(model, device)
    fill_random(model)
    return model.eval()


def synthetic_batch(config: Any, batch: int, text_tokens: int, device: torch.device, seed: int = 0) -> dict:
    gen = torch.Generator().manual_seed(seed)
    base_vocab = config.text_config.vocab_size - config.pad_to_multiple_of
    ids = torch.randint(3, base_vocab, (batch, text_tokens), generator=gen)
    ids[:, 0] = 1
    labels = ids.clone()
    labels[:, :-LOSS_TOKENS] = -100
    size = config.image_sizes[0]
    pixels = torch.randn(batch, 3 * config.num_backbones, size, size, generator=gen)
    return {"input_ids": ids.to(device), "attention_mask": torch.ones_like(ids).to(device),
            "pixel_values": pixels.to(device), "labels": labels.to(device)}


def train_steps(model: torch.nn.Module, batch: dict, steps: int, warmup: int, device: torch.device) -> float:
    """Median seconds of a training step: forward, backward, clip at 1.0, AdamW step, zero_grad."""
    from prismatic.training.optim import build_optimizer

    model.train()
    optimizer = build_optimizer(model, 1e-5, 0.0)
    params = [p for p in model.parameters() if p.requires_grad]
    times = []
    for i in range(warmup + steps):
        sync(device)
        start = time.perf_counter()
        loss = model(**batch).loss
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        sync(device)
        if i >= warmup:
            times.append(time.perf_counter() - start)
        if not torch.isfinite(loss.detach()).item():
            raise FloatingPointError(f"loss is {loss.item()} at step {i}")
    return statistics.median(times)


def lora_step_flops(a: memory.Analysis, batch: int, seq: int) -> float:
    """Model FLOPs of one LoRA step on a frozen base: the forward's matrix products (2 per weight and token; the
    attention's 4 x layers x seq^2 x width) and the backward's input gradients (as much again for the weights, twice
    for the attention); the adapters' own products and activation recomputation are not counted."""
    llm_weights = a.llm - a.embed  # the LM head runs on every position in training
    linear = 2 * llm_weights * seq + sum(2 * t.blocks_run * (4 * t.dim**2 + 2 * t.dim * t.mlp_dim) * t.tokens
                                         for t in a.towers)
    attention = 4 * a.llm_layers * seq**2 * a.hidden + sum(4 * t.blocks_run * t.tokens**2 * t.dim for t in a.towers)
    return batch * (2 * linear + 3 * attention)


# === The parts ===
def part_lora(s: Settings, device: torch.device) -> Iterator[Row]:
    config = shrunk_config(s.model_id)
    a = memory.analyze(s.model_id, "lora", s.lora_rank, "bf16", config=shrunk_config(s.model_id))
    seq = a.num_patches + s.text_tokens
    row = Row("lora", f"LoRA r={s.lora_rank}, batch {s.lora_batch}, bf16 base, fp32 adapters ({a.trainable:,}), "
                      f"activation ckpt, AdamW, FSDP2 world 1",
              predicted=memory.device_step(a, 1, s.lora_batch, seq)["peak"])
    reset_peak(device)
    model = random_model(config, "lora", s.lora_rank, device, shard=True)
    step_s = train_steps(model, synthetic_batch(config, s.lora_batch, s.text_tokens, device), s.steps, s.warmup, device)
    row.speed, row.peak = f"{1 / step_s:.2f} steps/s ({step_s:.3f} s/step, median of {s.steps})", peak_bytes(device)
    flops = lora_step_flops(a, s.lora_batch, seq)
    peak = bf16_peak_flops(device)
    mfu = f"MFU {flops / step_s / peak:.1%} of {peak / 1e12:.0f} TFLOP/s bf16" if peak else "MFU: no peak for this device"
    row.note = f"{flops / step_s / 1e12:.1f} TFLOP/s model FLOPs ({flops / 1e12:.1f} TFLOP a step); {mfu}"
    yield row


def fsdp_layers_that_fit(model_id: str, budget: float, batch: int, text_tokens: int) -> tuple[int, int, float]:
    """``(layers, of_layers, predicted peak)``: the most LLM layers whose predicted full fine-tuning peak on one
    rank (:func:`prismatic.bench.memory.device_step`) is within ``budget`` bytes (at least 1)."""
    full = memory.analyze(model_id, "full", config=shrunk_config(model_id))
    seq = full.num_patches + text_tokens

    def predicted(layers: int) -> float:
        a = full if layers == full.llm_layers else memory.analyze(model_id, "full",
                                                                  config=shrunk_config(model_id, layers))
        return memory.device_step(a, 1, batch, seq)["peak"]

    peak_full = predicted(full.llm_layers)
    if peak_full <= budget:
        return full.llm_layers, full.llm_layers, peak_full
    one = predicted(1)
    per_layer = (peak_full - one) / (full.llm_layers - 1)
    layers = max(1, min(full.llm_layers - 1, 1 + int((budget - one) // per_layer)))
    return layers, full.llm_layers, predicted(layers)


def part_fsdp(s: Settings, device: torch.device) -> Iterator[Row]:
    """Full fine-tuning through FSDP2 in a world of one, on as many LLM layers as fit (an out-of-memory error
    retries with two thirds of the layers, twice at most, and the row says so)."""
    full_layers = shrunk_config(s.model_id).text_config.num_hidden_layers
    if s.fsdp_layers is not None:
        layers, why = s.fsdp_layers, "--fsdp-layers"
    else:
        layers, full_layers, _ = fsdp_layers_that_fit(s.model_id, s.fit_fraction * card_bytes(device), s.fsdp_batch,
                                                      s.text_tokens)
        why = f"the full state does not fit {s.fit_fraction:.0%} of the card"
    notes: list[str] = []
    for attempt in range(3):
        a = memory.analyze(s.model_id, "full", config=shrunk_config(s.model_id, layers))
        predicted = memory.device_step(a, 1, s.fsdp_batch, a.num_patches + s.text_tokens)["peak"]
        cut = "" if layers == full_layers else f" (LLM cut to {layers} of {full_layers} layers: {why})"
        row = Row("fsdp", f"full FT, FSDP2 full-shard world 1, batch {s.fsdp_batch}, bf16 compute, fp32 reduce, "
                          f"activation ckpt, AdamW; {a.trainable:,} trainable{cut}", predicted=predicted)
        try:
            step_s = _fsdp_steps(s, device, layers)
        except (torch.OutOfMemoryError, RuntimeError) as exc:
            # NCCL and cuBLAS report a full card as RuntimeError ("CUDA error: out of memory",
            # "CUBLAS_STATUS_ALLOC_FAILED"), not as torch.OutOfMemoryError
            if not is_out_of_memory(exc) or attempt == 2 or layers == 1:
                raise
            notes.append(f"out of memory at {layers} layers ({error_text(exc)[:80]})")
            del exc
            gc.collect()
            if device.type == "cuda":
                torch.cuda.empty_cache()
            layers, why = max(1, layers * 2 // 3), "retried after out of memory"
            continue
        row.speed, row.peak = f"{1 / step_s:.2f} steps/s ({step_s:.3f} s/step, median of {s.steps})", peak_bytes(device)
        row.note = "; ".join([*notes, f"{a.trainable / step_s / 1e9:.2f} G trainable params updated / s"])
        yield row
        return


def _fsdp_steps(s: Settings, device: torch.device, layers: int) -> float:
    config = shrunk_config(s.model_id, layers)
    reset_peak(device)
    model = random_model(config, "full", s.lora_rank, device, shard=True)
    return train_steps(model, synthetic_batch(config, s.fsdp_batch, s.text_tokens, device), s.steps, s.warmup, device)


def copy_bandwidth(device: torch.device, gib: float = 1.0) -> float:
    """Bytes per second of a device-to-device copy (read + write) of ``gib`` GiB, best of 5."""
    src = torch.empty(int(gib * 2**30), dtype=torch.uint8, device=device)
    dst = torch.empty_like(src)
    best = float("inf")
    for _ in range(5):
        sync(device)
        start = time.perf_counter()
        dst.copy_(src)
        sync(device)
        best = min(best, time.perf_counter() - start)
    return 2 * src.numel() / best


class Limit:
    """The bandwidth limit of one call: ``n`` decode steps, each reading the LLM's weights once."""

    def __init__(self, model: Any, device: torch.device) -> None:
        self.n = model.get_action_dim() * model.config.action_chunk
        self.weight_bytes = sum(p.numel() * p.element_size() for p in model.language_model.parameters())
        self.bandwidth = copy_bandwidth(device, 1.0 if device.type == "cuda" else 0.25)
        self.step_s = self.weight_bytes / self.bandwidth

    def row(self) -> Row:
        return Row("inference", f"bandwidth limit of one decode step: LLM weights {self.weight_bytes / 1e9:.2f} GB / "
                                f"measured copy bandwidth {self.bandwidth / 1e9:.0f} GB/s",
                   speed=f"{self.step_s * 1e3:.2f} ms per step ({1 / (self.step_s * self.n):.1f} Hz for {self.n} "
                         f"steps, LLM weights only)")

    def beside(self, seconds: float, batch: int) -> str:
        return f"{batch / seconds:.1f} Hz = {self.step_s * self.n / seconds:.0%} of the bandwidth limit"


def timed(fn: Callable[[], Any], warmup: int, iters: int, device: torch.device) -> float:
    """Median seconds of ``fn`` after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(iters):
        sync(device)
        start = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def part_inference(s: Settings, device: torch.device) -> Iterator[Row]:
    from prismatic.bench.inference import make_inputs
    from prismatic.bench.stages import decode_step_seconds

    config = shrunk_config(s.model_id)
    a = memory.analyze(s.model_id, "full", config=shrunk_config(s.model_id))
    reset_peak(device)
    model = inference_model(config, device)
    limit = Limit(model, device)
    yield limit.row()
    for batch in s.latency_batches:
        ids, pixels = make_inputs(config, batch, PROMPT_TOKENS, seed=0)
        ids, pixels = ids.to(device), pixels.to(device, torch.bfloat16)
        kv = 2 * a.llm_layers * (ids.shape[1] + a.num_patches + limit.n) * config.text_config.num_key_value_heads
        predicted = a.base * 2 + kv * config.text_config.head_dim * 2 * batch
        paths: list[tuple[str, Callable[[], Any], bool]] = [
            ("predict_action, default greedy loop (dynamic KV cache)", lambda: model.predict_action(ids, pixels), True),
            ("predict_action(use_generate=True): HF generate",
             lambda: model.predict_action(ids, pixels, use_generate=True), False),
            ("predict_action(static_cache=True): greedy loop on a static KV cache",
             lambda: model.predict_action(ids, pixels, static_cache=True), False),
        ]
        for what, fn, per_step in paths:
            row = Row("inference", f"{what}, batch {batch}, bf16, {ids.shape[1]}-token prompt", predicted=predicted)
            try:
                reset_peak(device)
                median = timed(fn, s.latency_warmup, s.latency_iters, device)
                row.speed = f"{median * 1e3:.1f} ms ({limit.beside(median, batch)}), median of {s.latency_iters}"
                if per_step and batch == s.latency_batches[0]:
                    step = decode_step_seconds(model, ids, pixels, False, 3, sync=lambda: sync(device))
                    row.speed += f"; {step * 1e3:.2f} ms per decode step"
                row.peak = peak_bytes(device)
            except Exception as exc:  # noqa: BLE001 - the row reports it, the next path runs
                row.note = error_text(exc)
            yield row


def quantize_llm(model: Any, bits: int, device: torch.device) -> int:
    """Replace the LLM's linear layers but the LM head with bitsandbytes int8 (LLM.int8, threshold 6) or NF4 (bf16
    compute) layers, quantizing each weight where it lies; returns the number replaced."""
    import bitsandbytes as bnb

    head = model.language_model.get_output_embeddings()
    replaced = 0
    for parent in list(model.language_model.modules()):
        for name, child in list(parent.named_children()):
            if not isinstance(child, torch.nn.Linear) or child is head:
                continue
            bias = child.bias is not None
            if bits == 8:
                new = bnb.nn.Linear8bitLt(child.in_features, child.out_features, bias, has_fp16_weights=False,
                                          threshold=6.0, device="meta")
                weight = bnb.nn.Int8Params(child.weight.data, requires_grad=False, has_fp16_weights=False)
            else:
                new = bnb.nn.Linear4bit(child.in_features, child.out_features, bias, compute_dtype=torch.bfloat16,
                                        quant_type="nf4", device="meta")
                weight = bnb.nn.Params4bit(child.weight.data, requires_grad=False, quant_type="nf4", module=new)
            new.weight = weight._quantize(device)  # on the weight's own device: no round trip through the host
            if bias:
                new.bias = child.bias
            setattr(parent, name, new)
            replaced += 1
    if device.type == "cpu" and bits == 4:
        from prismatic.models.checkpoint import disable_unsupported_cpu_4bit_kernels

        disable_unsupported_cpu_4bit_kernels(model)
    return replaced


def part_quantized(s: Settings, device: torch.device) -> Iterator[Row]:
    for bits, what in ((8, "int8 (LLM.int8, threshold 6)"), (4, "NF4, bf16 compute")):
        row = Row("quantized", f"bitsandbytes {what} LLM linears, bf16 towers: predict_action greedy, batch 1")
        try:
            reset_peak(device)
            _quantized_latency(s, device, bits, row)
        except Exception as exc:  # noqa: BLE001 - the row reports it, the next one runs
            row.note = error_text(exc)
        gc.collect()
        yield row


def _quantized_latency(s: Settings, device: torch.device, bits: int, row: Row) -> None:
    from prismatic.bench.inference import make_inputs

    config = shrunk_config(s.model_id)
    model = inference_model(config, device)
    replaced = quantize_llm(model, bits, device)
    limit = Limit(model, device)  # the quantized weights' bytes
    ids, pixels = make_inputs(config, 1, PROMPT_TOKENS, seed=0)
    ids, pixels = ids.to(device), pixels.to(device, torch.bfloat16)
    median = timed(lambda: model.predict_action(ids, pixels), 1, max(3, s.latency_iters // 3), device)
    row.speed = f"{median * 1e3:.1f} ms ({limit.beside(median, 1)})"
    row.peak = peak_bytes(device)
    row.note = f"{replaced} layers; LLM weights {limit.weight_bytes / 1e9:.2f} GB"


def compiled_step_seconds(decoder: Any, run: Callable[[], Any], iters: int, device: torch.device) -> float:
    """Seconds of one compiled decode step: the arguments of the last step of ``run()`` replayed ``iters`` times
    (the same shapes, dtypes and cache: no new graph; a longer ``tokens`` call would need a longer cache, and so a
    new compile)."""
    step, seen = decoder._step, {}

    def spy(*args: Any) -> Any:
        # copies: the token input is a CUDA graph's output buffer, which later replays overwrite (reading an
        # overwritten output is an error under CUDA graph trees); the cache stays itself (static addresses)
        seen["args"] = tuple(a.clone() if isinstance(a, torch.Tensor) else a for a in args)
        return step(*args)

    decoder._step = spy
    try:
        run()
    finally:
        decoder._step = step
    if "args" not in seen:
        raise RuntimeError("the compiled decoder ran no decode step")
    with torch.inference_mode():  # as in CompiledDecoder.tokens: another grad mode would fail a guard and recompile
        return timed(lambda: step(*seen["args"]), 2, iters, device)


def part_compiled(s: Settings, device: torch.device) -> Iterator[Row]:
    from prismatic.bench.inference import make_inputs

    if device.type != "cuda":
        raise NotRun("compiling takes minutes on a CPU (tests/models/test_decoding.py covers the compiled decoder)")

    config = shrunk_config(s.model_id)
    reset_peak(device)
    model = inference_model(config, device)
    limit = Limit(model, device)
    ids, pixels = make_inputs(config, 1, PROMPT_TOKENS, seed=0)
    ids, pixels = ids.to(device), pixels.to(device, torch.bfloat16)
    row = Row("compiled", "predict_action(compile=True): compiled towers + decode step, static cache"
                          f"{', CUDA graphs' if device.type == 'cuda' else ''}, batch 1, bf16, {ids.shape[1]}-token prompt")
    start = time.perf_counter()
    model.predict_action(ids, pixels, compile=True)
    compile_s = time.perf_counter() - start
    median = timed(lambda: model.predict_action(ids, pixels, compile=True), s.latency_warmup, s.latency_iters, device)
    step = compiled_step_seconds(model.compiled_decoder(), lambda: model.predict_action(ids, pixels, compile=True),
                                 20, device)
    row.speed = (f"{median * 1e3:.1f} ms ({limit.beside(median, 1)}), median of {s.latency_iters}; "
                 f"{step * 1e3:.2f} ms per decode step (limit {limit.step_s * 1e3:.2f})")
    row.peak, row.note = peak_bytes(device), f"first call (compiling) {compile_s:.0f} s"
    yield row
