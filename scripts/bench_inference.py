#!/usr/bin/env python
"""Inference speed and memory of OpenVLA per precision, side by side in one process.

    python scripts/bench_inference.py [--model tiny-dinosiglip+tiny-llama] [--device auto] [--quant]
                                      [--precisions fp32,bf16,int8,int4] [--batch-sizes 1,4,8] [--iters 5]
    python scripts/bench_inference.py --model prism-dinosiglip-224px+7b     # on a GPU: bf16, int8, int4
    python scripts/bench_inference.py --stages --model prism-dinosiglip-224px+perf-llama --threads 1 \
        --variants fp32,bf16,bf16+compile,bf16/fp32 --batch-sizes 1,4,8    # where the time goes
    python scripts/bench_inference.py --stages --model prism-dinosiglip-224px+perf-llama --threads 1 \
        --variants fp32,bf16,w8a8,w8a8+compile --batch-sizes 1,8           # int8 linear layers (CPU)
    python scripts/bench_inference.py --heads tokens l1 --action-chunk 8 --batch-sizes 1,8 --json heads.json \
        --model tiny-dinosiglip+tiny-llama,prism-dinosiglip-224px+perf-llama   # the action heads, both sizes

What is measured, and how: :mod:`prismatic.bench.inference`. Prints one row per precision (Hz of ``generate`` and
of the fast path at batch 1, actions per second per batch size, peak and weights memory, token agreement with the
unquantized reference) and, with ``--json``, writes the results to a file.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Optional

import torch

from prismatic.models.action_heads import HEADS
from prismatic.bench.inference import (
    TINY_MODEL,
    Result,
    Settings,
    choose_precisions,
    machine_line,
    mib,
    resolve_device,
    run,
)


def parse_args(argv: Optional[list[str]] = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default=TINY_MODEL,
                        help="named model config (prismatic.conf.models); with --heads, several comma-separated "
                             f"(e.g. {TINY_MODEL},prism-dinosiglip-224px+perf-llama)")
    parser.add_argument("--device", default="auto", help="auto (cuda if available) | cpu | cuda | cuda:N")
    parser.add_argument("--precisions", default=None,
                        help="comma-separated; default fp32,bf16 on the CPU (+ int8,int4 with --quant), "
                             "bf16,int8,int4 on a GPU")
    parser.add_argument("--quant", action="store_true", help="add int8 and int4 (bitsandbytes) on the CPU")
    parser.add_argument("--batch-sizes", default="1,4,8")
    parser.add_argument("--iters", type=int, default=5, help="timed calls per measurement (the median is kept)")
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--prompt-len", type=int, default=24, help="prompt tokens (the release's are about 20-30)")
    parser.add_argument("--agree-inputs", type=int, default=16, help="fixed inputs for the token agreement")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    parser.add_argument("--json", default=None, help="also write the results to this JSON file")
    parser.add_argument("--heads", nargs="+", default=None, choices=list(HEADS),
                        help="compare action heads instead of precisions (in the first of --precisions, default "
                             "fp32; see prismatic/bench/heads.py)")
    parser.add_argument("--action-chunk", type=int, default=8, help="actions per query of the chunked heads")
    parser.add_argument("--stages", action="store_true",
                        help="time each stage per --variants (see prismatic/bench/stages.py)")
    parser.add_argument("--variants", default="fp32,bf16,bf16+compile,bf16/fp32",
                        help="with --stages: PRECISION[/LLM_PRECISION][+compile], comma-separated; the first two "
                             "are the references (fp32 for agreement, the second for the speed ratio)")
    args = parser.parse_args(argv)
    args.batch_sizes = sorted({int(b) for b in args.batch_sizes.split(",")} | {1})
    return args


def print_table(results: list[Result], batch_sizes: list[int], reference: str) -> None:
    mem_name = "peak CUDA MiB" if torch.cuda.is_available() and results and results[0].peak_bytes else "peak RSS MiB"
    headers = ["precision", "weights MiB", "generate Hz (b1)", "fast Hz (b1)", "fast/generate"]
    headers += [f"actions/s b{b}" for b in batch_sizes] + [mem_name, f"token agreement vs {reference}", "load s"]
    rows = []
    for r in results:
        agreement = "reference" if r.precision == reference else ("-" if r.agreement is None else f"{r.agreement:.3f}")
        rows.append([r.precision, mib(r.weights_bytes), f"{r.generate_hz:.2f}", f"{r.fast_hz:.2f}",
                     f"{r.fast_hz / r.generate_hz:.2f}x"] + [f"{r.actions_per_s[b]:.2f}" for b in batch_sizes]
                    + [mib(r.peak_bytes), agreement, f"{r.load_s:.1f}"])
    print("| " + " | ".join(headers) + " |")
    print("|" + "|".join("---" for _ in headers) + "|")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    ratios = ", ".join(f"{r.precision} {r.fast_hz / r.generate_hz:.2f}x" for r in results)
    print(f"\nfast path / generate at batch 1: {ratios}")
    base = results[0]
    rel = ", ".join(f"{r.precision} {r.actions_per_s[max(batch_sizes)] / base.actions_per_s[max(batch_sizes)]:.2f}x"
                    for r in results[1:])
    if rel:
        print(f"actions/s at batch {max(batch_sizes)} relative to {base.precision}: {rel}")


def main(argv: Optional[list[str]] = None) -> list[Result]:
    args = parse_args(argv)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    precisions, reference = choose_precisions(args.precisions, device, args.quant)
    settings = Settings(batch_sizes=args.batch_sizes, iters=args.iters, warmup=args.warmup, prompt_len=args.prompt_len,
                        agree_inputs=args.agree_inputs, seed=args.seed)

    print(f"# {args.model} on {device} ({machine_line(device)})")
    if args.stages:
        from prismatic.bench.stages import print_stages_table, run_stages
        from prismatic.models.precision import cpu_bf16_report, cpu_int8_report

        variants = [v.strip() for v in args.variants.split(",") if v.strip()]
        if device.type == "cpu":
            print("# " + cpu_bf16_report()[1] + "; " + cpu_int8_report()[1])
        rows = run_stages(args.model, variants, args.batch_sizes, args.iters, args.warmup, args.prompt_len, device,
                          args.seed)
        print()
        # issue 14's yardstick is bf16 eager (the release's speed at that precision) wherever it was measured
        print_stages_table(rows, baseline="bf16" if "bf16" in variants else variants[0])
        if args.json:
            Path(args.json).write_text(json.dumps([r.row() for r in rows], indent=2) + "\n")
        return rows
    if args.heads:
        from prismatic.bench.heads import print_heads_table, run_heads

        precision = args.precisions.split(",")[0].strip() if args.precisions else "fp32"
        rows = [row for model in args.model.split(",")
                for row in run_heads(model.strip(), args.heads, args.action_chunk, args.batch_sizes, args.iters,
                                     args.warmup, args.prompt_len, device, args.seed, precision=precision)]
        print()
        print_heads_table(rows)
        if args.json:
            Path(args.json).write_text(json.dumps([r.row() for r in rows], indent=2) + "\n")
        return rows
    load = f", load average {os.getloadavg()[0]:.1f}" if hasattr(os, "getloadavg") else ""
    print(f"# iters {args.iters} (median), warmup {args.warmup}, prompt {args.prompt_len} tokens, "
          f"agreement over {args.agree_inputs} inputs x action_dim tokens{load}")
    results = run(args.model, device, precisions, reference, settings)
    print()
    print_table(results, args.batch_sizes, reference or "-")
    if args.json:
        Path(args.json).write_text(json.dumps([r.__dict__ for r in results], indent=2, default=str) + "\n")
    return results


if __name__ == "__main__":
    main()
