"""Inference speed and memory of OpenVLA per precision, side by side in one process (``scripts/bench_inference.py``).

The model is a named config (``prismatic.conf.models``) with random weights, saved once in the released layout to a
temporary folder; every precision is then loaded from it by ``load_checkpoint`` (the server's loader), so int8 / int4
go through the same bitsandbytes path as ``deploy.py --load_in_8bit / --load_in_4bit``. For each precision it measures:

- Hz of ``predict_action(use_generate=True)`` (HF ``generate``) and of the fast path at batch 1, and their ratio;
- actions per second of the fast path at each batch size;
- peak memory: CUDA ``max_memory_allocated`` on a GPU, the process's peak RSS (``VmHWM``, reset per precision) on
  the CPU; and the weights' memory (``get_memory_footprint()``);
- token agreement with the unquantized reference (fp32 on the CPU, bf16 on a GPU) on a fixed set of inputs.

Inputs are synthetic (a fixed-length prompt of random non-action ids ending in the "▁" token, random pixel values),
so preprocessing is not timed and no tokenizer download is needed. Random weights make agreement pessimistic: their
logits are close to ties, so small numeric changes flip the argmax more often than in a trained model.
"""

from __future__ import annotations

import gc
import platform
import statistics
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import torch

from prismatic.util.rss import peak_rss_bytes, reset_peak_rss

TINY_MODEL = "tiny-dinosiglip+tiny-llama"
UNQUANTIZED = ("fp32", "bf16", "fp16")
DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}


@dataclass
class Result:
    precision: str
    weights_bytes: int = 0
    generate_hz: float = float("nan")
    fast_hz: float = float("nan")
    actions_per_s: dict[int, float] = field(default_factory=dict)
    peak_bytes: int = 0
    agreement: Optional[float] = None
    load_s: float = 0.0


@dataclass
class Settings:
    """How each precision is measured (``scripts/bench_inference.py`` flags of the same names)."""

    batch_sizes: list[int] = field(default_factory=lambda: [1, 4, 8])  # sorted, 1 included
    iters: int = 5  # timed calls per measurement (the median is kept)
    warmup: int = 1
    prompt_len: int = 24  # prompt tokens (the release's are about 20-30)
    agree_inputs: int = 16  # fixed inputs for the token agreement
    seed: int = 0


# === Memory ===
def reset_peak_memory(device: torch.device) -> None:
    """Start a new peak: CUDA's counter, or the kernel's RSS high-water mark (``clear_refs`` 5, Linux)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)
        return
    reset_peak_rss()


def peak_memory(device: torch.device) -> int:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device)
    return peak_rss_bytes()


# === Model and inputs ===
def bench_norm_stats(action_dim: int = 7) -> dict[str, Any]:
    stats = {"q01": [-1.0] * action_dim, "q99": [1.0] * action_dim, "min": [-1.5] * action_dim,
             "max": [1.5] * action_dim, "mean": [0.0] * action_dim, "std": [0.5] * action_dim,
             "mask": [True] * (action_dim - 1) + [False]}
    return {"bench": {"action": stats, "num_transitions": 1, "num_trajectories": 1}}


def build_checkpoint(model_id: str, out_dir: Path, device: torch.device, seed: int) -> Path:
    """A random-weight model of config ``model_id`` saved in the released layout (bf16 weights on a GPU)."""
    from prismatic.conf.models import ModelConfig
    from prismatic.models.checkpoint import save_checkpoint
    from prismatic.models.backbones.llm.llama2 import get_llm_spec
    from prismatic.models.materialize import build_processor, build_tokenizer, build_vla, vla_config

    model_cfg = ModelConfig.named(model_id)
    if get_llm_spec(model_cfg.llm_backbone_id).tokenizer_path:  # shipped with the repo (the tiny models)
        tokenizer = build_tokenizer(model_cfg)
        config = vla_config(model_cfg, bench_norm_stats(), tokenizer)
    else:
        # No download: the vocabulary comes from the LLM spec (32000 -> 32064 for Llama-2) and the shipped tiny
        # tokenizer only serves to write the checkpoint's tokenizer files (the inputs are synthetic ids).
        tokenizer = build_tokenizer(ModelConfig.named(TINY_MODEL))
        config = vla_config(model_cfg, bench_norm_stats(), None)
    torch.manual_seed(seed)
    model = build_vla(config, device=device).eval()
    if device.type == "cuda":
        model = model.to(torch.bfloat16)
    path = save_checkpoint(model, build_processor(config, tokenizer), out_dir / "bench-openvla", overwrite=True)
    del model
    free_memory(device)
    return path


def make_inputs(config: Any, n: int, prompt_len: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` synthetic prompts (BOS, random non-action ids, "▁") and random pixel values, fixed by ``seed``."""
    gen = torch.Generator().manual_seed(seed)
    base_vocab = config.text_config.vocab_size - config.pad_to_multiple_of
    hi = min(base_vocab - config.n_action_bins, 29000)
    ids = torch.randint(3, hi, (n, prompt_len), generator=gen)
    ids[:, 0] = 1
    ids[:, -1] = config.space_token_id
    channels = 6 if config.use_fused_vision_backbone else 3
    size = config.image_sizes[0]
    pixels = torch.randn(n, channels, size, size, generator=gen)
    return ids, pixels


def free_memory(device: torch.device) -> None:
    gc.collect()
    if device.type == "cuda":
        torch.cuda.empty_cache()


def load_variant(path: Path, precision: str, device: torch.device) -> Any:
    from prismatic.models.checkpoint import load_checkpoint

    compute = torch.bfloat16 if device.type == "cuda" else torch.float32
    if precision in UNQUANTIZED:
        model, _ = load_checkpoint(path, dtype=DTYPES[precision], device=device)
    elif precision in ("int8", "int4"):
        model, _ = load_checkpoint(path, dtype=compute, device=device, load_in_8bit=precision == "int8",
                                   load_in_4bit=precision == "int4")
    else:
        raise ValueError(f"unknown precision {precision!r}; use fp32, bf16, fp16, int8 or int4")
    return model


# === Timing ===
def median_seconds(fns: list[Callable[[], Any]], iters: int, warmup: int, device: torch.device) -> list[float]:
    """Median seconds of each function, timed in turn within every iteration, so that a change in the machine's
    load during the run affects all of them alike (their ratio is what is compared)."""
    for _ in range(warmup):
        for fn in fns:
            fn()
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(iters):
        for fn, bucket in zip(fns, times):
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            start = time.perf_counter()
            fn()
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            bucket.append(time.perf_counter() - start)
    return [statistics.median(bucket) for bucket in times]


def action_tokens(model: Any, ids: torch.Tensor, pixels: torch.Tensor, batch: int) -> torch.Tensor:
    """Greedy action ids for the fixed inputs, ``batch`` rows at a time (the inputs need no re-alignment)."""
    n = model.get_action_dim()
    out = []
    for start in range(0, len(ids), batch):
        rows = ids[start:start + batch].to(model.device)
        mask = torch.ones_like(rows)
        pv = pixels[start:start + batch].to(model.device, model.vision_dtype)
        out.append(model.greedy_action_tokens(rows, mask, pv, n).cpu())
    return torch.cat(out)


def bench_precision(path: Path, precision: str, device: torch.device, settings: Settings,
                    reference_tokens: Optional[torch.Tensor], agree_inputs: tuple[torch.Tensor, torch.Tensor]
                    ) -> tuple[Result, torch.Tensor]:
    free_memory(device)
    reset_peak_memory(device)
    start = time.perf_counter()
    model = load_variant(path, precision, device)
    result = Result(precision, weights_bytes=model.get_memory_footprint(), load_s=time.perf_counter() - start)
    ids, pixels = make_inputs(model.config, max(settings.batch_sizes), settings.prompt_len, settings.seed + 1)
    ids, pixels = ids.to(device), pixels.to(device)

    def predict(batch: int, use_generate: bool = False) -> Any:
        return model.predict_action(input_ids=ids[:batch], pixel_values=pixels[:batch], use_generate=use_generate)

    generate_s, fast_s = median_seconds([lambda: predict(1, True), lambda: predict(1)], settings.iters, settings.warmup,
                                        device)
    result.generate_hz, result.fast_hz = 1.0 / generate_s, 1.0 / fast_s
    batched = [b for b in settings.batch_sizes if b > 1]
    seconds = median_seconds([lambda b=b: predict(b) for b in batched], settings.iters, settings.warmup, device)
    result.actions_per_s = {1: result.fast_hz, **{b: b / t for b, t in zip(batched, seconds)}}
    tokens = action_tokens(model, *agree_inputs, batch=max(settings.batch_sizes))
    if reference_tokens is not None:
        result.agreement = (tokens == reference_tokens).float().mean().item()
    result.peak_bytes = peak_memory(device)
    model = None  # frees it (the closures above hold the same cell)
    free_memory(device)
    return result, tokens


# === Setup and run ===
def mib(n: int) -> str:
    return f"{n / 2**20:,.1f}"


def machine_line(device: torch.device) -> str:
    if device.type == "cuda":
        what = torch.cuda.get_device_name(device)
    else:
        from prismatic.models.precision import cpu_model_name

        what = f"{cpu_model_name()}, {torch.get_num_threads()} torch threads"
    return f"{what}; torch {torch.__version__}; python {platform.python_version()}"


def resolve_device(name: str) -> torch.device:
    """``auto`` -> cuda if available, else cpu; anything else as given."""
    return torch.device(("cuda" if torch.cuda.is_available() else "cpu") if name == "auto" else name)


def choose_precisions(requested: Optional[str], device: torch.device, quant: bool = False
                      ) -> tuple[list[str], Optional[str]]:
    """The precisions to run (comma-separated ``requested``, else the device's default) and the reference among
    them (the first unquantized one), which comes first so that every later precision can be compared with it."""
    if requested:
        precisions = [p.strip() for p in requested.split(",") if p.strip()]
    elif device.type == "cuda":
        precisions = ["bf16", "int8", "int4"]
    else:
        precisions = ["fp32", "bf16"] + (["int8", "int4"] if quant else [])
    reference = next((p for p in precisions if p in UNQUANTIZED), None)
    if reference is not None:
        precisions = [reference] + [p for p in precisions if p != reference]
    return precisions, reference


def run(model_id: str, device: torch.device, precisions: list[str], reference: Optional[str], settings: Settings,
        log: Callable[..., Any] = print) -> list[Result]:
    """Write a random-weight checkpoint of ``model_id`` to a temporary folder and measure every precision (in
    order; ``reference`` must come first); progress goes to ``log``."""
    results: list[Result] = []
    with tempfile.TemporaryDirectory(prefix="bench-inference-") as tmp:
        start = time.perf_counter()
        path = build_checkpoint(model_id, Path(tmp), device, settings.seed)
        log(f"# random-weight checkpoint written in {time.perf_counter() - start:.1f} s")
        from prismatic.models.configuration_prismatic import OpenVLAConfig

        agree_inputs = make_inputs(OpenVLAConfig.from_pretrained(path), settings.agree_inputs, settings.prompt_len,
                                   settings.seed)
        reference_tokens = None
        for precision in precisions:
            result, tokens = bench_precision(path, precision, device, settings, reference_tokens, agree_inputs)
            if precision == reference:
                reference_tokens = tokens
            results.append(result)
            log(f"# {precision} done: fast {result.fast_hz:.2f} Hz, generate {result.generate_hz:.2f} Hz", flush=True)
    return results
