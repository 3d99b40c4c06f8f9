"""Training throughput and peak memory of the training step, per variant, side by side in one run.

    python scripts/bench_train.py [--model tiny-dinosiglip+tiny-llama] [--batch-size 8] [--steps 10]
    python scripts/bench_train.py --model prism-dinosiglip-224px+7b --batch-size 8   # on a GPU
    python scripts/bench_train.py --quickstart [--steps 20]   # the quick start's CPU step: old vs new settings

Each variant (training stage x mixed precision x activation checkpointing x fused AdamW) runs the real training
step, in its own subprocess so that its peak memory is its own (:mod:`prismatic.bench.train`). Ratios are against
the first variant. ``--quickstart`` runs the quick start's own step under the trainer's old and new CPU settings
(:mod:`prismatic.bench.train_speed`): steps/s, samples/s, model FLOPs utilization and the loss curves side by side.
"""

from __future__ import annotations

import argparse

from prismatic.bench.train import measure_variants


def quickstart_table(steps: int) -> None:
    from prismatic.bench.train_speed import RECIPE, measure

    rows = measure(steps=steps)
    base = rows[0]
    print(f"{RECIPE}, batch 32, {base['cores']} cores, median of {steps} steps; MFU = step FLOPs "
          f"({base['step_gflop']:.1f} GFLOP forward + backward) / step time / measured matmul rate")
    print("| settings | torch threads | step s | steps/s | samples/s | vs before | matmul GFLOP/s | MFU |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['name']} | {r['threads']} | {r['step_s']:.3f} | {r['steps_per_s']:.2f} | {r['samples_per_s']:.1f} | "
              f"{r['steps_per_s'] / base['steps_per_s']:.2f}x | {r['matmul_gflops']:.0f} | {100 * r['mfu']:.1f} % |")
    marks = sorted({0, len(base["losses"]) // 2, len(base["losses"]) - 1})
    print("\nloss at step " + ", ".join(str(m + 1) for m in marks) + " (same initial weights, same batches):")
    for r in rows:
        print(f"- {r['name']}: " + ", ".join(f"{r['losses'][m]:.4f}" for m in marks))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="tiny-dinosiglip+tiny-llama")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1, help="torch threads on the CPU")
    parser.add_argument("--quickstart", action="store_true",
                        help="the quick start's step under the old and new CPU settings instead")
    args = parser.parse_args()
    if args.quickstart:
        quickstart_table(args.steps)
        return

    rows = measure_variants(args.model, args.batch_size, args.steps, args.warmup, args.threads)
    base = rows[0]
    print(f"model {args.model}, batch {args.batch_size}, device {base['device']}, median of {args.steps} steps")
    print("| stage | bf16 mixed precision | activation ckpt | fused AdamW | trainable params | step s | samples/s | "
          "vs first | peak MiB |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['stage']} | {r['mixed_precision']} | {r['checkpointing']} | {r['fused_adamw']} | "
              f"{r['trainable_params']:,} | "
              f"{r['step_s']:.3f} | {r['samples_per_s']:.1f} | {r['samples_per_s'] / base['samples_per_s']:.2f}x | "
              f"{r['peak_mib']:.0f} |")


if __name__ == "__main__":
    main()
