"""FAST tokens on a dataset's action chunks: reconstruction error and ids per chunk at several DCT scales.

    python scripts/bench_fast.py --data DATA_DIR [--dataset metaworld_mt] [--chunk 8] [--scales 2,5,10,20,50]
        [--vocab-size 1024] [--out table.md]

Fits the tokenizer on four fifths of the episodes and measures the held-out fifth (prismatic.bench.fast_round_trip),
beside the 256 bins on the same chunks. Prints a markdown table (and writes it to --out).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from prismatic.bench.fast_round_trip import episode_actions, markdown, round_trip_table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="the data root holding the RLDS dataset")
    parser.add_argument("--dataset", default="metaworld_mt")
    parser.add_argument("--chunk", type=int, default=8)
    parser.add_argument("--scales", default="2,5,10,20,50")
    parser.add_argument("--vocab-size", type=int, default=1024)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    episodes = episode_actions(args.data, args.dataset)
    rows, bins = round_trip_table(episodes, args.chunk, [float(s) for s in args.scales.split(",")], args.vocab_size)
    table = markdown(rows, bins, args.chunk, episodes[0].shape[1])
    print(table)
    if args.out is not None:
        args.out.write_text(table + "\n")


if __name__ == "__main__":
    main()
