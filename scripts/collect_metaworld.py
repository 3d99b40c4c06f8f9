#!/usr/bin/env python
"""Collect Meta-World scripted-expert demonstrations as the RLDS dataset ``metaworld_mt`` (or, with ``--format
lerobot``, as the LeRobot dataset ``metaworld_mt_lerobot``).

    python scripts/collect_metaworld.py --out DATA_DIR [--tasks window-open-v3,button-press-topdown-v3,drawer-open-v3]
        [--episodes-per-task 100] [--task-episodes TASK=N ...] [--action-noise 0.0] [--size 128] [--seed 0] [--camera close] [--workers N] [--overwrite]
        [--format rlds|lerobot] [--video-codec av1|h264|h264-rgb|none] [--lerobot-version v3.0|v2.1]

Runs each task's scripted expert on distinct *training* goals (MT1 seed ``2 * seed``; evaluation uses the
held-out goals of ``2 * seed + 1``), ending episodes on success, keeps the successful ones, and writes
``DATA_DIR/metaworld_mt/<DATASET_VERSION>`` (layout: :mod:`prismatic.eval.metaworld.dataset`). To train on it,
use DATA_DIR as the data root and name ``prismatic.eval.metaworld.dataset`` in the trainer's
``--data.dataset_modules``.

Rollouts are CPU-bound (physics and software rendering, one core each), so goals are rolled out in ``--workers``
processes at once (default: one per core), one goal per job; the episodes reach the writer in task and goal order,
so the dataset does not depend on the number of workers. The collection itself: :mod:`prismatic.eval.metaworld.collect`.

``--format lerobot`` writes ``DATA_DIR/metaworld_mt_lerobot`` (AV1 videos by default, as lerobot does; ``--video-codec
none`` keeps PNG frames) and trains with ``--dataset_modules prismatic.eval.metaworld.lerobot_dataset --vla.data_mix
metaworld_mt_lerobot`` (layout: :mod:`prismatic.eval.metaworld.lerobot_dataset`).
"""

from __future__ import annotations

import argparse
from typing import Optional

from prismatic.eval.metaworld.collect import DEFAULT_TASKS, collect, parse_task_episodes
from prismatic.eval.metaworld.env import DEFAULT_CAMERA
from prismatic.eval.metaworld.experts import check_action_noise


def main(argv: Optional[list[str]] = None) -> dict[str, dict[str, float]]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, help="tfds data_dir to write metaworld_mt/1.0.0 into")
    parser.add_argument("--tasks", default=DEFAULT_TASKS, help="comma-separated Meta-World task names")
    parser.add_argument("--episodes-per-task", type=int, default=100)
    parser.add_argument("--task-episodes", action="append", default=[], metavar="TASK=N",
                        help="another count for one task (repeatable), e.g. button-press-topdown-v3=135")
    parser.add_argument("--action-noise", type=float, default=0.0,
                        help="std of Gaussian noise added to the executed xyz actions; the expert's own actions are "
                             "recorded (DART); 0: plain expert rollouts")
    parser.add_argument("--size", type=int, default=128, help="frame height and width in pixels")
    parser.add_argument("--seed", type=int, default=0, help="goal seed (training goals: MT1 seed 2 * seed)")
    parser.add_argument("--camera", default=DEFAULT_CAMERA, help="'close' or a Meta-World camera name")
    parser.add_argument("--workers", type=int, default=None, help="rollout processes (default: one per core)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing metaworld_mt/1.0.0")
    parser.add_argument("--format", choices=("rlds", "lerobot"), default="rlds", help="dataset format to write")
    parser.add_argument("--video-codec", default="av1", choices=("av1", "h264", "h264-rgb", "none"),
                        help="--format lerobot: video codec of the frames (none: PNG images in the parquet, lossless)")
    parser.add_argument("--lerobot-version", default="v3.0", choices=("v3.0", "v2.1"), help="LeRobot layout")
    args = parser.parse_args(argv)
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    try:
        counts = parse_task_episodes(args.task_episodes, tasks, args.episodes_per_task)
        check_action_noise(args.action_noise)
    except ValueError as e:
        parser.error(str(e))
    if args.format == "lerobot":
        from prismatic.eval.metaworld.lerobot_dataset import collect_lerobot

        return collect_lerobot(args.out, tasks, counts, size=args.size, seed=args.seed,
                               camera=args.camera, overwrite=args.overwrite, workers=args.workers,
                               video_codec=None if args.video_codec == "none" else args.video_codec,
                               version=args.lerobot_version, action_noise=args.action_noise)
    return collect(args.out, tasks, counts, size=args.size, seed=args.seed, camera=args.camera,
                   overwrite=args.overwrite, workers=args.workers, action_noise=args.action_noise)


if __name__ == "__main__":
    main()
