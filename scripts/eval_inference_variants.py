#!/usr/bin/env python
"""Meta-World success of one trained checkpoint in several precisions, eager and compiled, on the same goals.

    python scripts/eval_inference_variants.py --checkpoint quickstart_out/runs/metaworld-tokens-parallel-k8-wrist/hf \
        --seed 0 --execute-steps 4 --variants fp32,bf16,bf16+compile,bf16/fp32 --threads 1 --json variants.json

``--seed`` picks the held-out goals as the quick start does (evaluate on the seed the checkpoint was trained for).
See :mod:`prismatic.eval.metaworld.inference_variants`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from prismatic.eval.metaworld.collect import DEFAULT_TASKS
from prismatic.eval.metaworld.inference_variants import evaluate_inference_variants, format_variants_table


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True, help="a released-layout directory (runs/<run>/hf)")
    parser.add_argument("--seed", type=int, required=True, help="the quick start's --seed of that checkpoint")
    parser.add_argument("--variants", default="fp32,bf16,bf16+compile",
                        help="PRECISION[/LLM_PRECISION][+compile], comma-separated; the first is the reference")
    parser.add_argument("--tasks", default=DEFAULT_TASKS)
    parser.add_argument("--episodes", type=int, default=20, help="held-out goals per task")
    parser.add_argument("--execute-steps", type=int, default=None, help="actions of each chunk executed open-loop")
    parser.add_argument("--ensemble", action="store_true",
                        help="execute at each step the mean of the overlapping chunks' predictions for it")
    parser.add_argument("--center-crop", action=argparse.BooleanOptionalAction, default=None,
                        help="override the checkpoint's policy settings (default: its own crop)")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    parser.add_argument("--json", type=Path, default=None, help="the rows, rewritten after every variant")
    args = parser.parse_args(argv)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    from prismatic.eval.metaworld.env import ensure_headless_gl

    ensure_headless_gl()
    rows = evaluate_inference_variants(args.checkpoint, [v for v in args.variants.split(",") if v],
                                       [t for t in args.tasks.split(",") if t], args.episodes, args.seed,
                                       execute_steps=args.execute_steps, ensemble=args.ensemble,
                                       center_crop=args.center_crop, json_path=args.json)
    print(format_variants_table(rows))
    return rows


if __name__ == "__main__":
    main()
