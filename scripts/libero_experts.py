#!/usr/bin/env python
"""Run the scripted LIBERO-Object experts (prismatic.eval.libero.experts) on random placements and tabulate them.

    python scripts/libero_experts.py --episodes 50 --out runs/libero_experts            # all ten tasks
    python scripts/libero_experts.py --tasks 1,4 --episodes 5 --seed-start 100 --out /tmp/experts

Episode i of a task starts from placement ``seed_start + i`` (``env.seed`` then ``env.reset()``: LIBERO's own
random placement, never the benchmark's stored initial states). The environments have no cameras unless
``--camera-size`` is given (the expert reads the state only; rendering only costs time). Writes
``OUT/episodes.jsonl`` one line per finished episode (a rerun with the same ``--out`` resumes; its
``init_state`` field holds the placement seed) and rewrites ``OUT/summary.json`` and ``OUT/summary.md`` (per task:
successes / placements, mean steps, seconds an episode) after every episode.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

from prismatic.eval.libero.evaluate import parse_tasks
from prismatic.eval.libero.experts import PickPlaceExpert, make_expert_env, run_expert_episode
from prismatic.eval.libero.results import EPISODES_FILE, EpisodeLog, summarize, wilson_interval
from prismatic.eval.libero.suites import LiberoSuite, max_steps_for


def machine() -> str:
    """``<cores>-core <CPU model>`` (from /proc/cpuinfo where there is one)."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()}-core {model}"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--suite", default="libero_object", help="a suite whose tasks are 'pick up the X and place it "
                   "in the basket' (default: libero_object)")
    p.add_argument("--tasks", default="all", help="task indices, e.g. '0,3,5-7' (default: all)")
    p.add_argument("--episodes", type=int, default=50, help="random placements per task")
    p.add_argument("--seed-start", type=int, default=0, help="placement seed of each task's first episode")
    p.add_argument("--max-steps", type=int, default=None, help="expert steps per episode (default: the release's "
                   "limit for the suite, 280 for libero_object)")
    p.add_argument("--camera-size", type=int, default=0, help="render cameras of this size (default 0: none)")
    p.add_argument("--out", type=Path, required=True, help="output folder (resumes what it already holds)")
    return p


def markdown_table(summary: dict[str, Any], meta: dict[str, Any]) -> str:
    """The per-task table: successes / placements (rate, 95 % Wilson interval), mean steps, seconds an episode."""
    lines = [f"LIBERO-Object scripted experts, {meta['date']}, {meta['machine']}, placement seeds "
             f"{meta['seed_start']}..{meta['seed_start'] + meta['episodes'] - 1}, cameras: "
             f"{meta['camera_size'] or 'none'}", "",
             "| task | success | rate (95 % Wilson) | mean steps | s / episode |", "|---|---|---|---|---|"]

    def row(label: str, e: dict[str, Any]) -> str:
        low, high = wilson_interval(e["successes"], e["episodes"])
        return (f"| {label} | {e['successes']} / {e['episodes']} | {100 * e['success_rate']:.0f} % "
                f"[{100 * low:.0f}, {100 * high:.0f}] | {e['mean_steps']:.0f} | {e['seconds'] / e['episodes']:.1f} |")

    lines += [row(f"{k}: {e['instruction']}", e) for k, e in summary["tasks"].items()]
    lines.append(row("all", summary["total"]))
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = build_parser().parse_args(argv)
    if args.episodes < 1:
        raise SystemExit("--episodes must be >= 1")
    suite = LiberoSuite(args.suite)
    tasks = parse_tasks(args.tasks, suite.n_tasks)
    max_steps = max_steps_for(args.suite, args.max_steps)
    log = EpisodeLog(args.out / EPISODES_FILE)
    meta = {"date": time.strftime("%Y-%m-%d"), "machine": machine(),
            "suite": args.suite, "episodes": args.episodes, "seed_start": args.seed_start,
            "camera_size": args.camera_size, "max_steps": max_steps}
    summary: dict[str, Any] = {}
    for index in tasks:
        task = suite.task(index)
        seeds = [s for s in range(args.seed_start, args.seed_start + args.episodes) if (index, s) not in log]
        if not seeds:
            continue
        env = make_expert_env(task, args.camera_size)
        try:
            for seed in seeds:
                expert = PickPlaceExpert.for_instruction(task.instruction)
                result = run_expert_episode(env, expert, seed, max_steps=max_steps)
                log.append({"task": index, "init_state": seed, "seed": seed, "instruction": task.instruction,
                            "object": expert.obj, "success": result.success, "steps": result.steps,
                            "attempts": result.attempts, "phase": result.phase, "seconds": result.seconds})
                print(f"task {index} ({expert.obj}) seed {seed}: {'success' if result.success else 'FAILURE'} in "
                      f"{result.steps} steps, {result.attempts} grasp(s), {result.seconds:.1f} s", flush=True)
                summary = summarize(log.records.values())
                (args.out / "summary.json").write_text(json.dumps({"meta": meta, **summary}, indent=2) + "\n")
                (args.out / "summary.md").write_text(markdown_table(summary, meta))
        finally:
            env.close()
    summary = summarize(log.records.values())
    if summary["tasks"]:
        print(markdown_table(summary, meta))
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
