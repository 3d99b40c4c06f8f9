"""The quick start's training in the real trainer (data pipeline included) under the old and new CPU settings:
step times side by side, and the loss curves of fp32 against bf16 autocast (``scripts/bench_train.py --trainer
DATA_DIR`` and ``--curves DATA_DIR``).

Each run is the quick start's own training command (:func:`prismatic.eval.metaworld.training.trainer_args` of the
default variant: its recipe, data pipeline and schedule over the full 2,500 steps) on demonstrations already
collected in ``DATA_DIR`` (``scripts/collect_metaworld.py``), stopped after ``steps`` steps
(``--stop_after_step``), plus a setting's flags. ``--trainer`` runs every setting ``rounds`` times in turn, so the
machine's drift falls on all of them, and reports the median step time. ``--curves`` runs fp32 and bf16 on two
trainer seeds, alternated (fp32 seed a, bf16 seed a, fp32 seed b, bf16 seed b): the gap between the two fp32 seeds
is the noise a precision's gap is read against.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
from pathlib import Path
from typing import Any, Sequence

#: the trainer's CPU settings compared by ``--trainer``: the settings before 2026-12-24, then fp32 and bf16 now
SETTINGS = {
    "before: FSDP2 at world size 1, one thread, fp32": ["--single_process_fsdp", "true", "--torch_threads", "1",
                                                          "--vla.enable_mixed_precision_training", "false"],
    "plain module, all cores, fp32": ["--vla.enable_mixed_precision_training", "false"],
    "plain module, all cores, bf16 autocast (fp32 attention)": ["--vla.enable_mixed_precision_training", "true"],
}
#: the precisions compared by ``--curves``, as the trainer's flag value
PRECISIONS = {"fp32": "false", "bf16": "true"}


def run_trainer(data_dir: Path, run_root: Path, run_id: str, flags: Sequence[str], steps: int) -> dict[str, Any]:
    """One trainer process: the default quick start's first ``steps`` steps with ``flags``; its losses, step times
    and median step time (from step 6: the first steps warm up)."""
    from prismatic.eval.metaworld.training import TRAINER_COMMAND, trainer_args
    from prismatic.eval.metaworld.variants import QUICKSTART_DEFAULT

    args = trainer_args(data_dir, run_root, None, QUICKSTART_DEFAULT, resume=False)
    args[args.index("--run_id") + 1] = run_id
    args += [*flags, "--stop_after_step", str(steps), "--save_interval", str(10 * steps), "--export_at_end", "false"]
    proc = subprocess.run([*TRAINER_COMMAND, *args], capture_output=True, text=True,
                          env={**os.environ, "WANDB_MODE": "disabled", "TF_CPP_MIN_LOG_LEVEL": "2"})
    if proc.returncode != 0:
        raise SystemExit(f"the {run_id} run failed:\n{proc.stderr[-3000:]}")
    rows = [json.loads(line) for line in (run_root / run_id / "metrics.jsonl").read_text().splitlines() if line]
    times = [r["step_time"] for r in rows]
    return {"losses": [r["loss"] for r in rows], "step_times": times, "step_s": statistics.median(times[5:])}


def measure_settings(data_dir: Path, run_root: Path, steps: int = 150, rounds: int = 2) -> list[dict[str, Any]]:
    """Every setting of :data:`SETTINGS`, ``rounds`` times in turn; per setting its median step time over the rounds,
    every round's, and the loss at the last step of each round (the same data and seed in all)."""
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name in SETTINGS}
    for r in range(rounds):
        for i, (name, flags) in enumerate(SETTINGS.items()):
            runs[name].append(run_trainer(data_dir, run_root, f"setting{i}-round{r}", flags, steps))
    rows = []
    for name, per_round in runs.items():
        rows.append({"name": name, "step_s": statistics.median(run["step_s"] for run in per_round),
                     "round_step_s": [run["step_s"] for run in per_round],
                     "last_loss": per_round[0]["losses"][-1]})
    return rows


def settings_table(rows: list[dict[str, Any]], batch_size: int = 32) -> str:
    base = rows[0]["step_s"]
    lines = ["| settings | step s (median) | each round | steps/s | samples/s | vs before | loss at the last step |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        each = " / ".join(f"{t:.3f}" for t in r["round_step_s"])
        lines.append(f"| {r['name']} | {r['step_s']:.3f} | {each} | {1 / r['step_s']:.2f} | "
                     f"{batch_size / r['step_s']:.1f} | {base / r['step_s']:.2f}x | {r['last_loss']:.4f} |")
    return "\n".join(lines)


def measure_curves(data_dir: Path, run_root: Path, steps: int = 500, seeds: Sequence[int] = (7, 8)
                   ) -> list[dict[str, Any]]:
    """fp32 and bf16 for each trainer seed, alternated; every run's losses and median step time."""
    runs = []
    for seed in seeds:
        for precision, value in PRECISIONS.items():
            flags = ["--seed", str(seed), "--vla.enable_mixed_precision_training", value]
            run = run_trainer(data_dir, run_root, f"{precision}-seed{seed}", flags, steps)
            runs.append({"precision": precision, "seed": seed, **run})
    return runs


def window_means(losses: Sequence[float], window: int) -> list[float]:
    return [statistics.fmean(losses[i:i + window]) for i in range(0, len(losses), window)]


def curves_table(runs: list[dict[str, Any]], window: int = 100) -> str:
    """Mean loss per window for every run, then each precision's gap to fp32 on the same seed beside the gap between
    the fp32 seeds, and the step times."""
    by = {(r["precision"], r["seed"]): r for r in runs}
    seeds = sorted({r["seed"] for r in runs})
    n = len(runs[0]["losses"])
    heads = [f"{i + 1}-{min(i + window, n)}" for i in range(0, n, window)]
    lines = ["| run | " + " | ".join(f"loss, steps {h}" for h in heads) + " | step s (median) | steps/s vs fp32 |",
             "|---" * (len(heads) + 3) + "|"]
    for r in runs:
        base = by[("fp32", r["seed"])]["step_s"]
        lines.append(f"| {r['precision']}, seed {r['seed']} | " + " | ".join(f"{m:.4f}" for m in
                     window_means(r["losses"], window)) + f" | {r['step_s']:.3f} | {base / r['step_s']:.2f}x |")
    if len(seeds) > 1 and all(("fp32", s) in by for s in seeds[:2]):
        a, b = (window_means(by[("fp32", s)]["losses"], window) for s in seeds[:2])
        lines.append(f"| fp32 seed {seeds[0]} - seed {seeds[1]} (the noise) | " +
                     " | ".join(f"{x - y:+.4f}" for x, y in zip(a, b)) + " | | |")
    for s in seeds:
        if ("bf16", s) in by:
            a, b = (window_means(by[(p, s)]["losses"], window) for p in ("bf16", "fp32"))
            lines.append(f"| bf16 - fp32, seed {s} | " + " | ".join(f"{x - y:+.4f}" for x, y in zip(a, b)) + " | | |")
    return "\n".join(lines)
