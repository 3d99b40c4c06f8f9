#!/usr/bin/env python
"""Collect scripted LIBERO-Object demonstrations as the RLDS dataset ``libero_object_scripted``.

    python scripts/collect_libero.py --out DATA_DIR [--episodes-per-task 20] [--tasks 0-9] [--size 128]
        [--action-noise 0.1] [--seed 0] [--workers N] [--overwrite]

Demonstration k of a task starts from a random placement (``env.reset()`` under a seed), never from the stored
initial states the evaluation uses; frames are stored as the LIBERO harness feeds them (rotated 180 degrees, JPEG),
no-op steps dropped, in the layout of the release's ``libero_*_no_noops`` data (:mod:`prismatic.eval.libero.dataset`).
Train on it with ``--data_root_dir DATA_DIR --dataset_modules [prismatic.eval.libero.dataset]`` and data mix
``libero_object_scripted`` (the recipe ``tiny+mx-libero-object``). The collection: :mod:`prismatic.eval.libero.collect`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Optional

from prismatic.eval.libero.collect import DEFAULT_SIZE, collect


def main(argv: Optional[list[str]] = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="data root (the dataset goes to OUT/libero_object_scripted)")
    p.add_argument("--episodes-per-task", type=int, default=20)
    p.add_argument("--tasks", default="all", help="task indices, e.g. '0,3,5-7' (default: all ten)")
    p.add_argument("--size", type=int, default=DEFAULT_SIZE, help="camera resolution (evaluate at the same)")
    p.add_argument("--action-noise", type=float, default=0.0, help="DART noise std on the executed position command")
    p.add_argument("--arm-start-noise", type=float, default=0.0, metavar="RAD",
                   help="std of the arm's start pose per joint (the stored initial states': 0.02)")
    p.add_argument("--seed", type=int, default=0, help="placement seed")
    p.add_argument("--workers", type=int, default=None, help="rollout processes (default: one per core)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    args = p.parse_args(argv)
    from prismatic.eval.libero.evaluate import parse_tasks

    tasks = None if args.tasks == "all" else parse_tasks(args.tasks, 10)
    return collect(args.out, args.episodes_per_task, tasks=tasks, size=args.size, seed=args.seed,
                   workers=args.workers, action_noise=args.action_noise, overwrite=args.overwrite,
                   arm_start_noise=args.arm_start_noise)


if __name__ == "__main__":
    main()
