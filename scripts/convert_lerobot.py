#!/usr/bin/env python
"""Move a dataset between RLDS and LeRobot, both ways, and print how to register the result for training.

    python scripts/convert_lerobot.py to-lerobot --data-dir DATA_DIR --name NAME --out LEROBOT_DIR
        [--fps 10] [--version v3.0|v2.1] [--video-codec none|av1|h264|h264-rgb] [--overwrite]
    python scripts/convert_lerobot.py to-rlds (--lerobot LEROBOT_DIR | --repo-id ORG/NAME) --out DATA_DIR --name NAME
        [--version 1.0.0] [--overwrite]
    python scripts/convert_lerobot.py snippet (--lerobot LEROBOT_DIR | --repo-id ORG/NAME) --name NAME

``--video-codec none`` (the default) keeps frames as PNG (lossless); ``av1`` is lerobot's default (lossy).
``--repo-id`` reads a hub dataset from the local caches only (download it first: ``hf download ORG/NAME
--repo-type dataset``). The conversion itself: :mod:`prismatic.vla.datasets.convert_formats`.
"""

from __future__ import annotations

import argparse
import re
import sys
from typing import Optional

from prismatic.vla.datasets.convert_formats import lerobot_to_rlds, registration_snippet, rlds_to_lerobot
from prismatic.vla.datasets.lerobot.meta import LeRobotFormatError, resolve_repo_id


def main(argv: Optional[list[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    to_lr = sub.add_parser("to-lerobot", help="RLDS dataset -> LeRobot folder")
    to_lr.add_argument("--data-dir", required=True, help="tfds data_dir holding NAME/<version>")
    to_lr.add_argument("--name", required=True, help="RLDS dataset name (NAME:1.2.0 picks a version)")
    to_lr.add_argument("--out", required=True, help="LeRobot dataset folder to write")
    to_lr.add_argument("--fps", type=int, default=10)
    to_lr.add_argument("--version", default="v3.0", choices=("v3.0", "v2.1"))
    to_lr.add_argument("--video-codec", default="none", choices=("none", "av1", "h264", "h264-rgb"))
    to_lr.add_argument("--instruction-key", default="language_instruction", help="step feature with the task text")
    to_lr.add_argument("--overwrite", action="store_true")
    for name, help_ in (("to-rlds", "LeRobot folder -> RLDS dataset"), ("snippet", "print the registration")):
        p = sub.add_parser(name, help=help_)
        src = p.add_mutually_exclusive_group(required=True)
        src.add_argument("--lerobot", help="LeRobot dataset folder (holds meta/info.json)")
        src.add_argument("--repo-id", help="hub dataset id, read from the local caches")
        p.add_argument("--name", required=True, help="dataset name to write / register")
        if name == "to-rlds":
            p.add_argument("--out", required=True, help="tfds data_dir to write NAME/<version> into")
            p.add_argument("--version", default="1.0.0")
            p.add_argument("--overwrite", action="store_true")
    args = parser.parse_args(argv)
    try:
        if args.command == "to-lerobot":
            root = rlds_to_lerobot(args.data_dir, args.name, args.out, fps=args.fps, version=args.version,
                                   video_codec=None if args.video_codec == "none" else args.video_codec,
                                   instruction_key=args.instruction_key, overwrite=args.overwrite)
            print(f"wrote {root}\n\nregister it for training with:\n")
            print(registration_snippet(re.sub(r"\W", "_", args.name.partition(":")[0]) + "_lerobot", root))
            return 0
        root = args.lerobot or resolve_repo_id(args.repo_id)
        if args.command == "to-rlds":
            path = lerobot_to_rlds(root, args.out, args.name, version=args.version, overwrite=args.overwrite)
            print(f"wrote {path}")
        else:
            print(registration_snippet(args.name, root))
        return 0
    except (LeRobotFormatError, FileExistsError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
