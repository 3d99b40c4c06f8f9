"""Training throughput and peak memory of the training step, per variant, side by side in one run.

    python scripts/bench_train.py [--model tiny-dinosiglip+tiny-llama] [--batch-size 8] [--steps 10]
    python scripts/bench_train.py --model prism-dinosiglip-224px+7b --batch-size 8   # on a GPU
    python scripts/bench_train.py --quickstart [--steps 20]   # the quick start's CPU step: old vs new settings
    python scripts/bench_train.py --trainer DATA_DIR [--steps 150 --rounds 2]   # the real trainer: old vs new
    python scripts/bench_train.py --curves DATA_DIR [--steps 500]   # its first steps in the trainer: fp32 vs bf16

Each variant (training stage x mixed precision x activation checkpointing x fused AdamW) runs the real training
step, in its own subprocess so that its peak memory is its own (:mod:`prismatic.bench.train`). Ratios are against
the first variant. ``--quickstart`` runs the quick start's own step under the trainer's old and new CPU settings
(:mod:`prismatic.bench.train_speed`): steps/s, samples/s, model FLOPs utilization and the loss curves side by side.
``--trainer`` and ``--curves`` run the quick start's training command itself on collected demonstrations for its
first steps (:mod:`prismatic.bench.train_curves`): the old and new settings' step times with the data pipeline, and
fp32 against bf16 autocast over two trainer seeds (mean loss per 100 steps, the gap between the precisions beside
the gap between the seeds).
"""

from __future__ import annotations

import argparse

from prismatic.bench.train import measure_variants


def quickstart_table(steps: int, rounds: int) -> None:
    from prismatic.bench.train_speed import RECIPE, measure
    from prismatic.util.cpu import cpu_bf16_report

    rows = measure(steps=steps, rounds=rounds)
    base = rows[0]
    print(f"{RECIPE}, batch 32, {base['cores']} cores, median of {steps} steps (median over {rounds} rounds of every "
          f"variant in turn); MFU = step FLOPs ({base['step_gflop']:.1f} GFLOP forward + backward) / step time / "
          f"measured matmul rate at the step's precision; {cpu_bf16_report()[1]}")
    print("| settings | torch threads | step s | each round | steps/s | samples/s | vs before | matmul GFLOP/s | MFU |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        each = " / ".join(f"{t:.3f}" for t in r["round_step_s"])
        print(f"| {r['name']} | {r['threads']} | {r['step_s']:.3f} | {each} | {r['steps_per_s']:.2f} | "
              f"{r['samples_per_s']:.1f} | {r['steps_per_s'] / base['steps_per_s']:.2f}x | {r['matmul_gflops']:.0f} | "
              f"{100 * r['mfu']:.1f} % |")
    marks = sorted({0, len(base["losses"]) // 2, len(base["losses"]) - 1})
    print("\nloss at step " + ", ".join(str(m + 1) for m in marks) + " (same initial weights, same batches):")
    for r in rows:
        print(f"- {r['name']}: " + ", ".join(f"{r['losses'][m]:.4f}" for m in marks))


def trainer_tables(data_dir: str, steps: int, rounds: int, curves: bool) -> None:
    import tempfile
    from pathlib import Path

    from prismatic.bench import train_curves
    from prismatic.util.cpu import cpu_bf16_report

    with tempfile.TemporaryDirectory() as runs:
        if curves:
            rows = train_curves.measure_curves(Path(data_dir), Path(runs), steps)
            print(f"the quick start's training command on {data_dir}, first {steps} of its 2,500 steps, fp32 and bf16 "
                  f"on two trainer seeds; {cpu_bf16_report()[1]}")
            print(train_curves.curves_table(rows))
        else:
            rows = train_curves.measure_settings(Path(data_dir), Path(runs), steps, rounds)
            print(f"the quick start's training command on {data_dir} (data pipeline included), first {steps} of its "
                  f"2,500 steps, batch 32, median step time from step 6, {rounds} rounds of every setting in turn; "
                  f"{cpu_bf16_report()[1]}")
            print(train_curves.settings_table(rows))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="tiny-dinosiglip+tiny-llama")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1, help="torch threads on the CPU")
    parser.add_argument("--quickstart", action="store_true",
                        help="the quick start's step under the old and new CPU settings instead")
    parser.add_argument("--rounds", type=int, default=1, help="--quickstart: every variant this many times in turn")
    parser.add_argument("--trainer", metavar="DATA_DIR", default=None,
                        help="the quick start's trainer on demonstrations in DATA_DIR: old vs new settings' step times")
    parser.add_argument("--curves", metavar="DATA_DIR", default=None,
                        help="the quick start's trainer on demonstrations in DATA_DIR: fp32 vs bf16 loss curves")
    args = parser.parse_args()
    if args.trainer or args.curves:
        trainer_tables(args.trainer or args.curves, args.steps, args.rounds, curves=bool(args.curves))
        return
    if args.quickstart:
        quickstart_table(args.steps, args.rounds)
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
