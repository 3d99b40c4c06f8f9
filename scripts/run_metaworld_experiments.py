"""Run Meta-World quick-start variants on the protocol's seeds, unattended and restartably, and tabulate them.

    # validation: heads {tokens K=1, l1 K=8 executing 4} x inputs {third-person, +wrist, +wrist +proprio}, seed 100
    python scripts/run_metaworld_experiments.py --phase validation --out mw_experiments
    # test: the chosen variant (the quick start's default) on seeds 0, 1, 2
    python scripts/run_metaworld_experiments.py --phase test --variant metaworld-tokens-parallel-k8-x4-wrist ...
        ... --out mw_experiments
    # the same, the three seeds at once (one torch thread each on 2 cores)
    python scripts/run_metaworld_experiments.py --phase test --variant metaworld-wrist --jobs 3 --out mw_experiments
    # longer training on the three validation seeds, in its own folder (the steps are part of OUT's settings)
    python scripts/run_metaworld_experiments.py --phase validation --variant metaworld --seeds 100,101,102 ...
        ... --train-steps 3000 --jobs 3 --out mw_steps3000
    # twice the demonstrations per task, likewise in its own folder
    python scripts/run_metaworld_experiments.py --phase validation --variant metaworld --seeds 100,101,102 ...
        ... --episodes-per-task 200 --jobs 3 --out mw_demos200
    # as many button-press transitions as the others' (its demonstrations are shorter), likewise in its own folder
    python scripts/run_metaworld_experiments.py --phase validation --variant metaworld-l1-k8-x4-wrist ...
        ... --seeds 100,101,102 --task-episodes button-press-topdown-v3=135 --jobs 3 --out mw_balanced
    # the default with a moving average of its weights (quickstart.py --ema), on the three validation seeds
    python scripts/run_metaworld_experiments.py --phase validation --variant metaworld-l1-k8-x4-wrist-ema ...
        ... --seeds 100,101,102 --jobs 3 --out mw_ema
    # demonstrations that show the expert recovering from noise in its actions (DART), likewise in its own folder
    python scripts/run_metaworld_experiments.py --phase validation --variant metaworld-l1-k8-x4-wrist ...
        ... --seeds 100,101,102 --action-noise 0.3 --jobs 3 --out mw_dart
    # one recipe trained with three trainer seeds on one seed's demonstrations, the three at once
    python scripts/run_metaworld_experiments.py --phase validation --variant metaworld-l1-k8-x4-wrist-b16-ts8 ...
        ... --variant metaworld-l1-k8-x4-wrist-b16-ts9 --variant metaworld-l1-k8-x4-wrist-b16-ts10 --seeds 102 ...
        ... --jobs 3 --out mw_b16
    # the parallel token head (the default since), likewise
    python scripts/run_metaworld_experiments.py --phase validation --variant metaworld-tokens-parallel-k8-x4-wrist-ts8 ...
        ... --variant metaworld-tokens-parallel-k8-x4-wrist-ts9 ... --seeds 102 --jobs 3 --out mw_tp
    # the plumbing, in minutes: 4 demonstrations, 3 training steps, 2 episodes per task
    python scripts/run_metaworld_experiments.py --phase validation --quick --out /tmp/mw_quick

Run it again with the same arguments to resume after an interruption or a failure: finished (variant, seed) pairs
are skipped. Logs: OUT/runner.log and OUT/logs/; records: OUT/records/; the table: OUT/table_<phase>.md
(scripts/metaworld_experiments/). ``--variant`` takes the names of
scripts/metaworld_experiments/named_variants.py (``metaworld-`` may be left off). Exits with 1 when a variant failed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from metaworld_experiments.named_variants import lookup
from metaworld_experiments.runner import DEFAULT_TIMEOUT_H, PHASE_SEEDS, run_experiments, validation_grid


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--phase", required=True, choices=sorted(PHASE_SEEDS))
    parser.add_argument("--out", type=Path, default=Path("mw_experiments"))
    parser.add_argument("--variant", action="append", default=None,
                        help="a named variant (metaworld, metaworld-wrist, metaworld-l1-k8-x4-wrist-proprio, ...: "
                             "scripts/metaworld_experiments/named_variants.py); "
                             "repeatable; the test phase needs exactly one; default (validation): the whole grid")
    parser.add_argument("--seeds", default=None,
                        help="comma-separated; default: 100 for validation, 0,1,2 for test")
    parser.add_argument("--quick", action="store_true", help="pass --quick to every quick start (plumbing check)")
    parser.add_argument("--tasks", default=None, help="comma-separated Meta-World tasks (default: the quick start's)")
    parser.add_argument("--train-steps", type=int, default=None,
                        help="training steps of every quick start (default: the recipe's 2,500); recorded in OUT, "
                             "so runs with other steps need another --out")
    parser.add_argument("--episodes-per-task", type=int, default=None,
                        help="expert demonstrations per task of every quick start (default: the quick start's 100); "
                             "recorded in OUT like --train-steps")
    parser.add_argument("--task-episodes", action="append", default=[], metavar="TASK=N",
                        help="another demonstration count for one task (repeatable); recorded in OUT likewise")
    parser.add_argument("--action-noise", type=float, default=None, metavar="SIGMA",
                        help="demonstrations executed with this std of xyz action noise, the expert's own actions "
                             "recorded (quickstart.py --action-noise); recorded in OUT likewise")
    parser.add_argument("--jobs", type=int, default=1,
                        help="quick starts run at once (every seed's first variant first), each with cores/jobs "
                             "torch threads (default 1)")
    parser.add_argument("--timeout-hours", type=float, default=DEFAULT_TIMEOUT_H,
                        help="a quick start running longer is killed and recorded as failed")
    args = parser.parse_args(argv)

    try:
        variants = [lookup(v) for v in args.variant] if args.variant else validation_grid()
    except KeyError as e:
        parser.error(e.args[0])
    if args.phase == "test" and (not args.variant or len(variants) != 1):
        parser.error("the test phase runs one chosen variant: pass --variant NAME once")
    seeds = [int(s) for s in args.seeds.split(",")] if args.seeds else [100] if args.phase == "validation" else [0, 1, 2]
    quickstart_args = (["--quick"] if args.quick else []) + (["--tasks", args.tasks] if args.tasks else [])
    quickstart_args += ["--train-steps", str(args.train_steps)] if args.train_steps else []
    quickstart_args += ["--episodes-per-task", str(args.episodes_per_task)] if args.episodes_per_task else []
    quickstart_args += [arg for item in args.task_episodes for arg in ("--task-episodes", item)]
    quickstart_args += ["--action-noise", str(args.action_noise)] if args.action_noise else []
    try:
        records = run_experiments(args.out, variants, seeds, args.phase, quickstart_args=quickstart_args,
                                  timeout_s=args.timeout_hours * 3600, jobs=args.jobs)
    except (ValueError, RuntimeError) as e:
        parser.error(str(e))
    print((args.out / f"table_{args.phase}.md").read_text())
    return 0 if all(r["status"] == "ok" for r in records) else 1


if __name__ == "__main__":
    sys.exit(main())
