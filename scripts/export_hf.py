"""Export a training run to a directory in the released HF layout (LoRA merged, with dataset statistics).

    python scripts/export_hf.py RUN_DIR OUT_DIR [--checkpoint RUN_DIR/checkpoints/step-0001000] [--dtype bf16]
        [--weights auto|ema|last] [--overwrite] [--push_to_hub REPO_ID [--private]]

``--push_to_hub`` writes a model card (``README.md``: the run, its data mix and ``unnorm_key``s) into OUT_DIR and
uploads the folder to the hub repository REPO_ID (created when missing; log in first with ``huggingface-cli login``).

Reads the sharded (DCP) checkpoint into one model allocated in ``--dtype`` (bf16 by default, as the release ships).
A run trained with ``--vla.ema_decay`` exports its moving average of the weights unless ``--weights last``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from prismatic.models.hub import push_to_hub
from prismatic.training.runs import EXPORT_WEIGHTS, export_run


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--checkpoint", type=Path, default=None, help="a checkpoint directory (default: the latest)")
    parser.add_argument("--dtype", default="bf16", choices=["bf16", "fp32", "fp16"])
    parser.add_argument("--weights", default="auto", choices=EXPORT_WEIGHTS,
                        help="the run's moving average (ema; auto: when it kept one) or its last weights")
    parser.add_argument("--overwrite", action="store_true")
    parser.add_argument("--push_to_hub", metavar="REPO_ID", default=None, help="upload the export to this hub repo")
    parser.add_argument("--private", action="store_true", help="with --push_to_hub: create the repo private")
    args = parser.parse_args(argv)
    out = export_run(args.run_dir, args.out_dir, args.checkpoint, overwrite=args.overwrite, dtype=args.dtype,
                     weights=args.weights)
    print(out)
    if args.push_to_hub:
        print(push_to_hub(out, args.push_to_hub, run_dir=args.run_dir, private=args.private))


if __name__ == "__main__":
    main()
