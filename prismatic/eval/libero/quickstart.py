"""A LIBERO-Object number made on the CPU: scripted demonstrations, the tiny VLA trained on them, the LIBERO harness.

    python vla_scripts/libero_quickstart.py [--out libero_out] [--split validation|test] [--episodes-per-task N]
        [--action-noise SIGMA] [--arm-start-noise RAD] [--proprio] [--bf16] [--train-steps N] [--workers W] [--quick]

1. collects ``N`` scripted-expert demonstrations per task of LIBERO-Object from random placements (never the
   benchmark's stored initial states) with both cameras at 128 px, as the RLDS dataset ``libero_object_scripted``
   (``OUT/data``; :mod:`~prismatic.eval.libero.collect`);
2. trains the tiny VLA recipe ``tiny+mx-libero-object`` on it with the trainer (``OUT/runs/<run>``, exported in the
   released HF layout under ``hf/``); ``--proprio``: ``tiny+mx-libero-object-proprio``, which also reads the 8-D
   robot state (run ``libero-object-proprio``, beside the other in the same ``OUT``); ``--bf16``: under bf16
   autocast with fp32 master weights (run ``...-bf16``; exported and evaluated in fp32);
3. evaluates the exported checkpoint with the LIBERO harness (:func:`~prismatic.eval.libero.evaluate.evaluate_suite`,
   unchanged: the release's episode, its step limit and post-processing), ``W`` processes each taking whole tasks,
   on the split's stored initial states: ``validation`` = states 0-9 of every task (for every choice), ``test`` =
   states 10-19 (reported once); the cameras render at the collection's 128 px, the only protocol setting that
   differs from the release's (a 7B evaluated by ``scripts/eval_libero.py`` keeps 256);
4. runs the scripted expert and a random policy on the same initial states, prints the per-task table and writes
   ``OUT/results_<split>.json``.

Each stage reuses what a previous run of the same ``OUT`` finished (the dataset when it was collected with the same
settings, the trained run, finished episodes), so an interrupted run resumes. ``--quick`` is the plumbing check:
two tasks, two demonstrations each, 3 training steps, one initial state of at most 20 steps.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import subprocess
import time
from pathlib import Path
from typing import Any, Sequence

SUITE = "libero_object"
#: the training recipe and run id (configs/tiny/<run id>.yaml's) without / with the robot state as an input
RECIPES = {False: ("tiny+mx-libero-object", "libero-object"),
           True: ("tiny+mx-libero-object-proprio", "libero-object-proprio")}
DATASET_MODULE = "prismatic.eval.libero.dataset"
SPLITS = {"validation": tuple(range(0, 10)), "test": tuple(range(10, 20))}
COLLECTION_FILE = "collection.json"


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    from prismatic.eval.libero.collect import DEFAULT_SIZE

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("libero_out"))
    p.add_argument("--split", default="validation", choices=sorted(SPLITS),
                   help="stored initial states evaluated: validation 0-9 (choices), test 10-19 (the report)")
    p.add_argument("--tasks", default="all", help="LIBERO-Object task indices, e.g. '0,3,5-7' (default: all ten)")
    p.add_argument("--episodes-per-task", type=int, default=20, help="expert demonstrations per task")
    p.add_argument("--action-noise", type=float, default=0.0, metavar="SIGMA",
                   help="std of the Gaussian noise added to the expert's executed position command while its own "
                        "action is recorded (DART); 0: plain expert rollouts")
    p.add_argument("--arm-start-noise", type=float, default=0.0, metavar="RAD",
                   help="std of each demonstration's arm start pose per joint, in radians; the benchmark's stored "
                        "initial states were made with 0.02 (0: every demonstration starts from the rest pose)")
    p.add_argument("--size", type=int, default=DEFAULT_SIZE, help="camera resolution of collection and evaluation")
    p.add_argument("--seed", type=int, default=0, help="collection seed (the placements)")
    p.add_argument("--proprio", action="store_true",
                   help="train the recipe that also reads the 8-D robot state (tiny+mx-libero-object-proprio)")
    p.add_argument("--bf16", action="store_true",
                   help="train under bf16 autocast with fp32 master weights (evaluated in fp32); the run is named -bf16")
    p.add_argument("--train-steps", type=int, default=None, help="default: the recipe's max_steps")
    p.add_argument("--max-steps", type=int, default=None, help="policy steps per episode (default: the release's "
                                                                 "280 for LIBERO-Object)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="processes for collection, evaluation and baselines (default: one per core)")
    p.add_argument("--quick", action="store_true", help="plumbing check (see the module docstring)")
    args = p.parse_args(argv)
    if args.quick:
        args.tasks, args.episodes_per_task = "0,1", 2
        args.train_steps, args.max_steps = args.train_steps or 3, args.max_steps or 20
    if args.episodes_per_task < 1 or args.workers < 1 or args.action_noise < 0 or args.arm_start_noise < 0:
        p.error("--episodes-per-task and --workers must be >= 1, --action-noise and --arm-start-noise >= 0")
    return args


def recorded_settings(record: dict[str, Any]) -> dict[str, Any] | None:
    """The collection settings a ``collection.json`` holds; one written before the settings had their own key
    (2026-12-24, its statistics beside them) gives the same settings from those keys; one from before the arm's
    start noise (2026-12-25) had none."""
    if "settings" in record:
        return {"arm_start_noise": 0.0, **record["settings"]}
    keys = ("episodes_per_task", "size", "seed", "action_noise")
    if isinstance(record.get("tasks"), dict) and all(k in record for k in keys):
        return {"tasks": sorted(int(t) for t in record["tasks"]), **{k: record[k] for k in keys},
                "arm_start_noise": 0.0}
    return None


def collect_once(data_dir: Path, tasks: list[int], args: argparse.Namespace) -> float | None:
    """Collect the demonstrations unless ``data_dir`` holds a finished collection with the same settings; returns
    the minutes it took (None: reused)."""
    from prismatic.eval.libero.collect import collect
    from prismatic.util.jsonable import write_json_atomic

    wanted = {"tasks": tasks, "episodes_per_task": args.episodes_per_task, "size": args.size, "seed": args.seed,
              "action_noise": args.action_noise, "arm_start_noise": args.arm_start_noise}
    record = data_dir / COLLECTION_FILE
    if record.is_file():
        done = recorded_settings(json.loads(record.read_text()))
        if done == wanted:
            print(f"[1/4] reusing the demonstrations in {data_dir}")
            return None
        raise ValueError(f"{data_dir} holds demonstrations collected with other settings ({done}, now {wanted}); "
                         f"use another --out")
    print(f"[1/4] collecting {args.episodes_per_task} expert demonstrations per task ({len(tasks)} tasks)")
    stats = collect(data_dir, args.episodes_per_task, tasks=tasks, size=args.size, seed=args.seed,
                    workers=args.workers, action_noise=args.action_noise, overwrite=True,
                    arm_start_noise=args.arm_start_noise)
    write_json_atomic(record, {"settings": wanted, "collection": stats})  # last: only a finished one is reused
    return stats["minutes"]


def training_command(data_dir: Path, run_root: Path, args: argparse.Namespace) -> tuple[Path, list[str]]:
    """The run folder of ``args``' recipe and the trainer command that trains (or resumes) it there."""
    from prismatic.eval.metaworld.training import SAVE_INTERVAL, TRAINER_COMMAND

    vla_type, run_id = RECIPES[args.proprio]
    run_dir = run_root / (run_id + ("-bf16" if args.bf16 else "") + ("-quick" if args.quick else ""))
    cmd = [*TRAINER_COMMAND, "--vla.type", vla_type,
           "--data_root_dir", str(data_dir), "--run_root_dir", str(run_root), "--run_id", run_dir.name,
           "--dataset_modules", f"[{DATASET_MODULE}]", "--wandb", "false", "--data_threads", "2",
           "--save_interval", str(SAVE_INTERVAL), "--export_dtype", "fp32"]
    if args.bf16:
        cmd += ["--vla.enable_mixed_precision_training", "true"]
    if args.train_steps is not None:
        cmd += ["--vla.max_steps", str(args.train_steps)]
    if (run_dir / "checkpoints").is_dir() and any((run_dir / "checkpoints").iterdir()):
        cmd += ["--resume", "true"]
    return run_dir, cmd


def train_once(data_dir: Path, run_root: Path, args: argparse.Namespace) -> tuple[Path, float | None]:
    """Train the recipe in a process of its own (resuming a half-finished run) unless it finished; returns the run
    folder and the wall minutes of this call's training (None: reused)."""
    from prismatic.eval.metaworld.training import check_reusable, requested_steps

    run_dir, cmd = training_command(data_dir, run_root, args)
    if (run_dir / "hf" / "config.json").is_file():
        check_reusable(run_dir, requested_steps(cmd, RECIPES[args.proprio][0]))
        print(f"[2/4] reusing the trained VLA in {run_dir / 'hf'}")
        return run_dir, None
    print("[2/4] training:", " ".join(cmd[2:]))
    start = time.perf_counter()
    subprocess.run(cmd, check=True)
    return run_dir, (time.perf_counter() - start) / 60


def _evaluate_tasks(job: tuple[str, str, list[int], tuple[int, ...], int, int | None]) -> None:
    """In a worker process: the harness on some tasks, one torch thread (the workers share the cores)."""
    checkpoint, out_dir, tasks, inits, camera_size, max_steps = job
    import torch

    torch.set_num_threads(1)
    from prismatic.eval.libero.evaluate import evaluate_suite
    from prismatic.eval.libero.policy import load_in_process_policy, resolve_protocol

    policy, crop = load_in_process_policy(checkpoint)
    protocol = resolve_protocol(policy, SUITE, center_crop=crop, max_steps=max_steps, camera_size=camera_size)
    evaluate_suite(policy, protocol, out_dir, tasks=tasks, init_states=inits, progress=False)


def evaluate_parallel(checkpoint: Path, out_dir: Path, tasks: list[int], inits: Sequence[int], camera_size: int,
                      workers: int, max_steps: int | None = None) -> dict[str, Any]:
    """The harness on ``tasks`` x ``inits`` in ``workers`` processes (tasks dealt round-robin), all appending to one
    ``episodes.jsonl`` (whole lines, distinct episodes: safe); then one summary of them all."""
    from prismatic.eval.libero.evaluate import SUMMARY_FILE
    from prismatic.eval.libero.results import EPISODES_FILE, EpisodeLog, summarize
    from prismatic.util.jsonable import write_json_atomic

    workers = max(1, min(workers, len(tasks)))
    jobs = [(str(checkpoint), str(out_dir), tasks[k::workers], tuple(inits), camera_size, max_steps)
            for k in range(workers)]
    if workers == 1:
        _evaluate_tasks(jobs[0])
    else:
        with mp.get_context("spawn").Pool(workers) as pool:
            pool.map(_evaluate_tasks, jobs, chunksize=1)
    wanted = {(t, i) for t in tasks for i in inits}
    summary = summarize(r for k, r in EpisodeLog(out_dir / EPISODES_FILE).records.items() if k in wanted)
    summary["protocol"] = json.loads((out_dir / "protocol.json").read_text())
    write_json_atomic(out_dir / SUMMARY_FILE, summary)
    return summary


def format_table(columns: dict[str, dict[str, Any]]) -> str:
    """Per task and overall: each column's successes / episodes and rate."""
    names = list(columns)
    first = columns[names[0]]
    lines = [f"{'task':<58}" + "".join(f"{n:>18}" for n in names)]
    for key, entry in first["tasks"].items():
        cells = []
        for n in names:
            e = columns[n]["tasks"].get(key)
            cells.append(f"{e['successes']:>4}/{e['episodes']:<3} {100 * e['success_rate']:5.1f} %" if e else "-")
        lines.append(f"{key + ': ' + entry['instruction']:<58.58}" + "".join(f"{c:>18}" for c in cells))
    cells = [f"{c['total']['successes']:>4}/{c['total']['episodes']:<3} {100 * c['total']['success_rate']:5.1f} %"
             for c in columns.values()]
    lines.append(f"{'mean over tasks':<58}" + "".join(f"{c:>18}" for c in cells))
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    start = time.perf_counter()
    args = parse_args(argv)
    os.environ.setdefault("WANDB_MODE", "disabled")
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    from prismatic.eval.libero.baselines import run_baselines
    from prismatic.eval.libero.evaluate import parse_tasks
    from prismatic.eval.libero.results import format_misses
    from prismatic.eval.libero.suites import LiberoSuite, select_gl_backend
    from prismatic.util.jsonable import write_json_atomic

    select_gl_backend()  # fail now, naming the fix, not after training
    out = args.out.resolve()
    tasks = parse_tasks(args.tasks, LiberoSuite(SUITE).n_tasks)
    inits = SPLITS[args.split][:1] if args.quick else SPLITS[args.split]

    collect_minutes = collect_once(out / "data", tasks, args)
    run_dir, train_minutes = train_once(out / "data", out / "runs", args)
    eval_dir = out / "eval" / run_dir.name / args.split
    print(f"[3/4] evaluating {run_dir.name} with the LIBERO harness on {args.split} initial states "
          f"{inits[0]}-{inits[-1]} ({args.workers} processes)")
    t0 = time.perf_counter()
    vla = evaluate_parallel(run_dir / "hf", eval_dir, tasks, inits, args.size, args.workers, args.max_steps)
    eval_minutes = (time.perf_counter() - t0) / 60
    print("[4/4] the scripted expert and a random policy on the same initial states")
    t0 = time.perf_counter()
    base = run_baselines(out / "baselines" / args.split, SUITE, tasks, inits, args.workers)
    baseline_minutes = (time.perf_counter() - t0) / 60

    table = format_table({"tiny VLA": vla, "scripted expert": base["expert"], "random": base["random"]})
    results = {"split": args.split, "init_states": list(inits), "tasks": tasks, "run": str(run_dir),
               "vla": vla, "expert": base["expert"], "random": base["random"],
               "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
               "minutes": {"collect": collect_minutes, "train": train_minutes, "evaluate": eval_minutes,
                           "baselines": baseline_minutes, "end_to_end": (time.perf_counter() - start) / 60}}
    write_json_atomic(out / f"results_{args.split}.json", results)
    print()
    print(table)
    misses = {k: text for k, e in vla["tasks"].items() if (text := format_misses(e))}
    if misses:
        print("\nthe tiny VLA's misses, by the object each moved most ('nothing': none moved 2 cm):")
        print("\n".join(f"  task {k}: {text}" for k, text in misses.items()))
    m = results["minutes"]
    fmt = lambda v: "reused" if v is None else f"{v:.1f} min"  # noqa: E731
    print(f"\ncollection {fmt(m['collect'])}, training {fmt(m['train'])}, evaluation {m['evaluate']:.1f} min, "
          f"baselines {m['baselines']:.1f} min; this call {m['end_to_end']:.1f} min; results in "
          f"{out / f'results_{args.split}.json'}")
    return results


if __name__ == "__main__":
    main()
