"""The prepared one-GPU check of the 7B scale path (``bash scripts/gpu_check.sh``): one Markdown table.

On a 7B-shaped OpenVLA (``prism-dinosiglip-224px+7b``) with random weights, built the trainer's way (on ``meta``,
``to_empty`` on the device, a cheap ``normal_(std=0.02)`` fill, RoPE buffers recomputed by
``reset_nonpersistent_buffers``), on synthetic batches of the model's input shape (256 patches + 40 text tokens,
the last 8 supervised):

1. ``lora``: LoRA r=32 training steps through the trainer's FSDP2 wrap (a world of one): bf16 frozen base, fp32
   adapters, activation checkpointing on the Llama layers, AdamW + clipping; batch 8. Steps/s, peak memory.
2. ``fsdp``: a full-shard FSDP step (world of one) of full fine-tuning: fp32 master weights, bf16 compute, fp32
   gradient reduction, AdamW. The full 7B state (about 16 bytes a parameter, 120 GB) fits no single card, so the
   LLM is cut to the most layers whose predicted peak fits 85 % of the card (the row says how many).
3. ``inference``: ``predict_action`` at batch 1 in bf16: the default greedy loop, HF ``generate``
   (``use_generate=True``) and the static KV cache (``greedy_action_tokens(static_cache=True)``); median of 10
   calls after warm-up, peak memory of each.

Peak memory is ``torch.cuda.max_memory_allocated`` (reset per part); the "predicted" column is
:mod:`prismatic.bench.memory`'s arithmetic for the same shapes, so the table also checks it. Each part runs under
its own ``try``: an error (out of memory, say) is printed in its row and the next part runs. ``--device cpu
--tiny`` runs the same code on ``tiny-dinosiglip+tiny-llama`` on the CPU (peak = the process's RSS) in well under
a minute: ``tests/bench/test_gpu_check.py``.
"""

from __future__ import annotations

import argparse
import gc
import platform
import statistics
import time
from dataclasses import dataclass
from typing import Any, Callable

import torch

from prismatic.bench import memory

PARTS = ("lora", "fsdp", "inference")
LOSS_TOKENS = 8  # 7 action tokens + EOS


@dataclass
class Settings:
    model_id: str = memory.MODEL_7B
    device: str = "cuda"
    lora_rank: int = 32
    lora_batch: int = 8
    fsdp_batch: int = 8
    fsdp_layers: int | None = None  # None: the most that fit
    steps: int = 5
    warmup: int = 2
    latency_iters: int = 10
    latency_warmup: int = 3
    latency_batches: tuple[int, ...] = (1, 8)
    text_tokens: int = memory.TEXT_TOKENS
    fit_fraction: float = 0.85
    budget_s: float = 420.0
    parts: tuple[str, ...] = PARTS


@dataclass
class Row:
    part: str
    what: str
    speed: str = "-"
    peak: float | None = None
    predicted: float | None = None
    note: str = ""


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
    import os

    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def init_group(device: torch.device) -> None:
    """A process group of one (FSDP2 needs one): nccl on CUDA, gloo on the CPU."""
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo", store=dist.HashStore(), rank=0,
                                world_size=1)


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
        model = FSDPStrategy("fsdp-full-shard", True, True, True).shard(model, device, 1)
    model.to_empty(device=device)
    reset_nonpersistent_buffers(model, device)
    fill_random(model)
    return model


def synthetic_batch(config: Any, batch: int, text_tokens: int, device: torch.device, seed: int = 0) -> dict:
    gen = torch.Generator().manual_seed(seed)
    base_vocab = config.text_config.vocab_size - config.pad_to_multiple_of
    ids = torch.randint(3, base_vocab, (batch, text_tokens), generator=gen)
    ids[:, 0] = 1
    labels = ids.clone()
    labels[:, :-LOSS_TOKENS] = -100
    channels = 3 * config.num_backbones
    size = config.image_sizes[0]
    pixels = torch.randn(batch, channels, size, size, generator=gen)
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


# === The parts ===
def part_lora(s: Settings, device: torch.device) -> Row:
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
    return row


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


def part_fsdp(s: Settings, device: torch.device) -> Row:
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
        except torch.OutOfMemoryError as exc:
            if attempt == 2 or layers == 1:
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
        return row
    raise AssertionError("unreachable")


def _fsdp_steps(s: Settings, device: torch.device, layers: int) -> float:
    config = shrunk_config(s.model_id, layers)
    reset_peak(device)
    model = random_model(config, "full", s.lora_rank, device, shard=True)
    return train_steps(model, synthetic_batch(config, s.fsdp_batch, s.text_tokens, device), s.steps, s.warmup, device)


def part_inference(s: Settings, device: torch.device) -> list[Row]:
    from prismatic.bench.inference import bench_norm_stats, make_inputs
    from prismatic.models.materialize import build_vla
    from prismatic.training.model_init import reset_nonpersistent_buffers

    config = shrunk_config(s.model_id)
    config.norm_stats = bench_norm_stats()
    a = memory.analyze(s.model_id, "full", config=shrunk_config(s.model_id))
    reset_peak(device)
    model = build_vla(config, device="meta").to(torch.bfloat16)
    model.to_empty(device=device)
    reset_nonpersistent_buffers(model, device)
    fill_random(model)
    model.eval()
    from prismatic.bench.stages import decode_step_seconds

    n = model.get_action_dim()
    weight_bytes = sum(p.numel() * p.element_size() for p in model.language_model.parameters())
    bandwidth = copy_bandwidth(device, 1.0 if device.type == "cuda" else 0.25)
    rows = [Row("inference", f"bandwidth limit of one decode step: LLM weights {weight_bytes / 1e9:.2f} GB / "
                             f"measured copy bandwidth {bandwidth / 1e9:.0f} GB/s",
                speed=f"{weight_bytes / bandwidth * 1e3:.2f} ms per step ({bandwidth / weight_bytes / n:.1f} Hz "
                      f"for {n} steps, LLM weights only)")]
    for batch in s.latency_batches:
        ids, pixels = make_inputs(config, batch, 24, seed=0)
        ids, pixels = ids.to(device), pixels.to(device, torch.bfloat16)
        rows += latency_rows(s, model, ids, pixels, n, a, config, device, decode_step_seconds)
    return rows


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


def latency_rows(s: Settings, model: Any, ids: torch.Tensor, pixels: torch.Tensor, n: int, a: Any, config: Any,
                 device: torch.device, decode_step_seconds: Callable[..., float]) -> list[Row]:
    """Latency of each decoding path at one batch size, with the ms per decode step where it is measurable."""
    mask = torch.ones_like(ids)
    total = ids.shape[1] + a.num_patches + n
    kv = 2 * a.llm_layers * total * config.text_config.num_key_value_heads * config.text_config.head_dim * 2
    predicted = a.base * 2 + kv * ids.shape[0]
    batch = ids.shape[0]

    def static() -> Any:
        return model.decode_actions(model.greedy_action_tokens(ids, mask, pixels, n, static_cache=True).cpu().numpy())

    paths: list[tuple[str, Callable[[], Any], bool | None]] = [
        ("predict_action, default greedy loop (dynamic KV cache)", lambda: model.predict_action(ids, pixels), False),
        ("predict_action(use_generate=True): HF generate",
         lambda: model.predict_action(ids, pixels, use_generate=True), None),
        ("greedy_action_tokens(static_cache=True) + decode_actions", static, None),
    ]
    if device.type == "cuda":  # compiling takes minutes on a CPU; tests/models/test_decoding.py covers it there
        paths.append(("predict_action(compile=True): compiled towers + decode step, static cache, CUDA graphs",
                      lambda: model.predict_action(ids, pixels, compile=True), True))
    rows = []
    for what, fn, compiled in paths:
        row = Row("inference", f"{what}, batch {batch}, bf16, {ids.shape[1]}-token prompt", predicted=predicted)
        try:
            reset_peak(device)
            for _ in range(s.latency_warmup):
                fn()
            times = []
            for _ in range(s.latency_iters):
                sync(device)
                start = time.perf_counter()
                fn()
                sync(device)
                times.append(time.perf_counter() - start)
            median = statistics.median(times)
            row.speed = (f"{median * 1e3:.1f} ms ({batch / median:.1f} actions/s), median of {s.latency_iters}")
            if compiled is not None:
                step = decode_step_seconds(model, ids, pixels, compiled, 3, sync=lambda: sync(device))
                row.speed += f"; {step * 1e3:.2f} ms per decode step"
            row.peak = peak_bytes(device)
        except Exception as exc:  # noqa: BLE001 - the row reports it
            row.note = error_text(exc)
        rows.append(row)
    return rows


def error_text(exc: BaseException) -> str:
    first = (str(exc).strip().splitlines() or [""])[0]
    return f"ERROR {type(exc).__name__}: {first[:240]}".replace("|", "/")


def _stderr(*args: Any, **kwargs: Any) -> None:
    import sys

    print(*args, file=sys.stderr, **kwargs)


def run(s: Settings, log: Callable[..., Any] = _stderr) -> list[Row]:
    device = torch.device(s.device)
    init_group(device)
    started = time.perf_counter()
    rows: list[Row] = []
    runners: dict[str, Callable[[Settings, torch.device], Any]] = {
        "lora": part_lora, "fsdp": part_fsdp, "inference": part_inference}
    for part in s.parts:
        elapsed = time.perf_counter() - started
        if elapsed > s.budget_s:
            rows.append(Row(part, "-", note=f"skipped: {elapsed:.0f} s of the {s.budget_s:.0f} s budget used"))
            continue
        t0 = time.perf_counter()
        try:
            out = runners[part](s, device)
            rows.extend(out if isinstance(out, list) else [out])
        except KeyboardInterrupt:  # gpu_check.sh's time limit (SIGINT): print what there is
            rows.append(Row(part, "-", note="interrupted (time limit)"))
            break
        except Exception as exc:  # noqa: BLE001 - the row reports it, the next part runs
            rows.append(Row(part, "-", note=error_text(exc)))
        gc.collect()
        if device.type == "cuda":
            torch.cuda.empty_cache()
        log(f"# {part}: {time.perf_counter() - t0:.0f} s", flush=True)
    return rows


def machine(device: torch.device) -> str:
    if device.type == "cuda":
        props = torch.cuda.get_device_properties(device)
        what = f"{torch.cuda.get_device_name(device)}, {props.total_memory / 2**30:.1f} GiB, CUDA {torch.version.cuda}"
    else:
        what = f"CPU {platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads"
    return f"{what}; torch {torch.__version__}"


def table(rows: list[Row], s: Settings) -> str:
    device = torch.device(s.device)
    kind = "max_memory_allocated" if device.type == "cuda" else "process peak RSS, not comparable"

    def gb(v: float | None) -> str:
        return f"{v / memory.GB:,.2f}" if v is not None else "-"

    lines = [f"GPU check: {machine(device)}; model `{s.model_id}` with random weights", "",
             f"| part | what ran | speed | peak memory GB ({kind}) | predicted GB (bench_memory) | note |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r.part} | {r.what} | {r.speed} | {gb(r.peak)} | {gb(r.predicted)} | {r.note} |" for r in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--tiny", action="store_true", help=f"{memory.TINY_MODEL} instead of the 7B")
    parser.add_argument("--model", default=None)
    parser.add_argument("--parts", default=",".join(PARTS))
    parser.add_argument("--fsdp-layers", type=int, default=None, help="LLM layers of the FSDP part (default: fit)")
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--budget-s", type=float, default=420.0, help="start no part after this many seconds")
    args = parser.parse_args(argv)
    model_id = args.model or (memory.TINY_MODEL if args.tiny else memory.MODEL_7B)
    s = Settings(model_id=model_id, device=args.device, fsdp_layers=args.fsdp_layers, steps=args.steps,
                 budget_s=args.budget_s, parts=tuple(p for p in args.parts.split(",") if p))
    if s.device == "cpu":
        torch.set_num_threads(1)
    rows = run(s)
    print(table(rows, s), flush=True)


if __name__ == "__main__":
    main()
