#!/usr/bin/env python
"""Turn a folder of episodes into an RLDS dataset (TFRecords through tensorflow-datasets).

    python scripts/convert_to_rlds.py --episodes DIR --out DATA_DIR --name my_dataset [--version 1.0.0]

The input layout and its checks: :mod:`prismatic.vla.datasets.rlds.convert`. The script prints the
``register_dataset`` call that lets the training pipeline read the dataset (save it in a module and pass that module
to the trainer).
"""

from __future__ import annotations

import argparse
import re
import sys
from typing import Optional

from prismatic.vla.datasets.rlds.convert import ConversionError, check_episodes, convert, registration_snippet


def main(argv: Optional[list[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", required=True, help="folder of episode sub-folders")
    parser.add_argument("--out", required=True, help="data_dir to write into")
    parser.add_argument("--name", required=True, help="dataset (builder) name, e.g. my_robot_data")
    parser.add_argument("--version", default="1.0.0")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing version folder")
    args = parser.parse_args(argv)
    if not re.fullmatch(r"[a-z][a-z0-9_]*", args.name):
        parser.error(f"--name must be snake_case (lowercase letters, digits, underscores), got {args.name!r}")
    try:
        path = convert(args.episodes, args.out, args.name, args.version, args.overwrite)
    except (ConversionError, FileExistsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    _, layout = check_episodes(args.episodes)
    print(f"wrote {path}\n\nregister it for training with:\n")
    print(registration_snippet(args.name, "wrist_image" in layout, "state" in layout, layout["action"][0]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
