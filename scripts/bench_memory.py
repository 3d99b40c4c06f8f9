"""Per-rank peak host (CPU RAM) and device (GPU) memory of the scale path for OpenVLA 7B, by arithmetic; and a check
of the same formulas on the tiny config by measurement.

    python scripts/bench_memory.py                          # the 7B tables (8 ranks; arithmetic, seconds)
    python scripts/bench_memory.py --world-size 64 --worlds 1,8,64,256
    python scripts/bench_memory.py --check-tiny             # + predicted vs measured on the tiny configs (minutes)

Assumptions (bytes per parameter of each tensor kind, activations, what is excluded) and formulas:
:mod:`prismatic.bench.memory`; they are printed under the tables.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from prismatic.bench import memory, memory_check


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=memory.MODEL_7B)
    parser.add_argument("--world-size", type=int, default=8, help="ranks of the full fine-tuning table")
    parser.add_argument("--worlds", default="1,8,64", help="ranks of the by-world table (comma-separated)")
    parser.add_argument("--lora-rank", type=int, default=32)
    parser.add_argument("--full-batch", type=int, default=None, help=f"default: {memory.FULL_VLA}'s per-device batch")
    parser.add_argument("--lora-batch", type=int, default=None, help=f"default: {memory.LORA_VLA}'s per-device batch")
    parser.add_argument("--text-tokens", type=int, default=memory.TEXT_TOKENS, help="text tokens besides the patches")
    parser.add_argument("--check-tiny", action="store_true", help="measure the formulas on the tiny configs")
    parser.add_argument("--no-train", action="store_true", help="with --check-tiny: skip the two tiny training runs")
    parser.add_argument("--work-dir", type=Path, default=None, help="with --check-tiny: keep its files here")
    args = parser.parse_args()

    print(memory.report(args.model, args.world_size, [int(w) for w in args.worlds.split(",")], args.lora_rank,
                        args.full_batch, args.lora_batch, args.text_tokens))
    print("\n" + (memory.__doc__ or "").split("\n\n", 1)[1])
    if args.check_tiny:
        print("### Check on the tiny configs: predicted vs measured\n")
        if args.work_dir is not None:
            args.work_dir.mkdir(parents=True, exist_ok=True)
            table = memory_check.check_tiny(args.work_dir, lora_rank=args.lora_rank, train=not args.no_train,
                                      log=lambda *a, **k: None)
        else:
            with tempfile.TemporaryDirectory(prefix="bench-memory-") as tmp:
                table = memory_check.check_tiny(Path(tmp), lora_rank=args.lora_rank, train=not args.no_train,
                                          log=lambda *a, **k: None)
        print(table)


if __name__ == "__main__":
    main()
