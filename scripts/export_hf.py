"""Export a training run to a directory in the released HF layout (LoRA merged, with dataset statistics).

    python scripts/export_hf.py RUN_DIR OUT_DIR [--checkpoint RUN_DIR/checkpoints/step-0001000] [--dtype bf16]
        [--overwrite]

Reads the sharded (DCP) checkpoint into one model allocated in ``--dtype`` (bf16 by default, as the release ships).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from prismatic.training.runs import export_run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--checkpoint", type=Path, default=None, help="a checkpoint directory (default: the latest)")
    parser.add_argument("--dtype", default="bf16", choices=["bf16", "fp32", "fp16"])
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args()
    print(export_run(args.run_dir, args.out_dir, args.checkpoint, overwrite=args.overwrite, dtype=args.dtype))


if __name__ == "__main__":
    main()
