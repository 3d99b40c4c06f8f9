#!/usr/bin/env python
"""Write small, real RLDS datasets in the raw layouts of ``bridge_orig`` and ``fractal20220817_data``.

    python scripts/make_tiny_rlds.py --out DIR [--episodes 8] [--steps 10] [--size S] [--seed 0]

The data and its layouts: :mod:`prismatic.vla.datasets.rlds.tiny_datasets`. Without ``--size`` the images have the
real shapes (256 x 256 and 256 x 320).
"""

from __future__ import annotations

import argparse
from typing import Optional

from prismatic.vla.datasets.rlds.tiny_datasets import DATASET_NAMES, write_tiny_datasets


def main(argv: Optional[list[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="data_dir to write into")
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--size", type=int, default=None, help="image height (default: the real shapes)")
    parser.add_argument("--seed", type=int, default=0)
    names = list(DATASET_NAMES)
    parser.add_argument("--datasets", nargs="+", default=names, choices=names)
    args = parser.parse_args(argv)
    written = write_tiny_datasets(args.out, args.episodes, args.steps, args.size, args.seed, True, tuple(args.datasets))
    for name, path in written.items():
        print(f"wrote {name}: {args.episodes} episodes x {args.steps} steps -> {path}")


if __name__ == "__main__":
    main()
