"""Merge LoRA adapters into their base and write a checkpoint in the released HF layout.

    python scripts/merge_lora.py RUN_DIR|ADAPTER_DIR OUT_DIR [--dtype bf16|fp32] [--base BASE_DIR] [--overwrite]

RUN_DIR is a training run of vla_scripts/train.py (its latest checkpoint is exported, as by export_hf.py);
ADAPTER_DIR is a peft adapter folder (adapter_config.json + adapter_model.safetensors), merged onto --base or else
the adapter's base_model_name_or_path. The base is loaded once, in --dtype: one copy of the model in memory.
An adapter folder's own dataset_statistics.json replaces the base's in the merged checkpoint.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n".join(__doc__.splitlines()[3:]))
    parser.add_argument("source", type=Path, help="a training run directory or a peft adapter folder")
    parser.add_argument("out_dir", type=Path, help="where to write the merged checkpoint")
    parser.add_argument("--dtype", choices=("bf16", "fp32"), default="bf16",
                        help="merge and save in this dtype (default: bf16, as the release)")
    parser.add_argument("--base", type=Path, default=None,
                        help="the released-layout OpenVLA directory the adapter was trained on "
                             "(default: the adapter's base_model_name_or_path, when a local directory)")
    parser.add_argument("--overwrite", action="store_true", help="replace OUT_DIR if it exists")
    args = parser.parse_args()
    from prismatic.training.lora_merge import merge_lora  # after parsing: --help needs no torch

    print(merge_lora(args.source, args.out_dir, dtype=args.dtype, base=args.base, overwrite=args.overwrite))


if __name__ == "__main__":
    main()
