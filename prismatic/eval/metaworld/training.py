"""The quick start's training stage: the trainer (:func:`prismatic.training.train.train`, the same FSDP entry point
as the 7B runs) on the collected demonstrations, in a process of its own, resuming a half-finished run.

The trainer runs as ``python -m prismatic.eval.metaworld.training <trainer flags>`` (this module's entry point,
the command line of ``vla_scripts/train.py``), never a script by its path: the library does not depend on where
the repository's command lines are. A process of its own keeps the trainer's memory, threads and TensorFlow out of
the evaluation that follows.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

from prismatic.eval.metaworld.variants import QuickstartVariant

#: The registered experiment the quick start trains, and the module that registers its dataset.
VLA_TYPE = "tiny+mx-metaworld"
DATASET_MODULE = "prismatic.eval.metaworld.dataset"
#: Training checkpoints every this many steps (the trainer keeps the last two), so that an interrupted run resumes
#: near where it stopped instead of from scratch (the trainer's default interval is the whole 2,500-step run).
SAVE_INTERVAL = 250
#: How this process runs the trainer: ``python -m`` this module.
TRAINER_COMMAND = (sys.executable, "-m", "prismatic.eval.metaworld.training")


def training_loop_minutes(metrics_jsonl: Path) -> float:
    """Minutes the training loop ran (the sum of the logged step times): the same whether the run was trained in
    one go, resumed after an interruption (the trainer truncates the log to the checkpoint's step) or reused."""
    rows = [json.loads(line) for line in metrics_jsonl.read_text().splitlines() if line.strip()]
    return sum(r["step_time"] for r in rows if "step_time" in r) / 60


def trainer_args(data_dir: Path, run_root: Path, train_steps: int | None, variant: QuickstartVariant,
                 resume: bool) -> list[str]:
    """The trainer's flags for ``variant`` on the demonstrations in ``data_dir``: wandb off, checkpoints every
    :data:`SAVE_INTERVAL` steps, exported in fp32 (the quick start evaluates on the CPU in fp32)."""
    args = ["--vla.type", VLA_TYPE, "--data_root_dir", str(data_dir), "--run_root_dir", str(run_root),
            "--run_id", variant.run_name, "--dataset_modules", f"[{DATASET_MODULE}]",
            *variant.train_args(), "--vla.action_dim", "4",
            "--wandb", "false", "--data_threads", "2", "--save_interval", str(SAVE_INTERVAL),
            "--export_dtype", "fp32"]
    if train_steps is not None:
        args += ["--vla.max_steps", str(train_steps)]
    if resume:
        args += ["--resume", "true"]  # draccus wants a value
    return args


def requested_steps(cmd: Sequence[str], vla_type: str) -> Optional[int]:
    """The training steps a trainer command asks for: its last ``--vla.max_steps``, else the recipe's (None: the
    recipe counts epochs)."""
    values = [cmd[i + 1] for i, arg in enumerate(cmd[:-1]) if arg == "--vla.max_steps"]
    if values:
        return int(values[-1])
    from prismatic.conf.vla import VLAConfig

    steps = VLAConfig.named(vla_type).max_steps
    return None if steps is None else int(steps)


def check_reusable(run_dir: Path, steps: Optional[int]) -> None:
    """Refuse to reuse a finished run trained for another number of steps: the run's name does not say, and a
    ``--train-steps`` that silently did nothing would be read as its result."""
    config = run_dir / "run_config.json"
    done = json.loads(config.read_text())["vla"].get("max_steps") if config.is_file() else None
    if steps is not None and done is not None and int(done) != steps:
        raise ValueError(f"{run_dir} holds a finished run of {done} training steps, not the {steps} asked for: "
                         f"pass --train-steps {done} to evaluate it again, or another --out to train anew")


def train_vla(data_dir: Path, run_root: Path, train_steps: int | None,
              variant: QuickstartVariant = QuickstartVariant()) -> tuple[Path, float, Optional[float], str]:
    """Train ``variant`` as a user would (resuming from the last checkpoint of a half-finished run); returns the run
    dir, the training loop's minutes, the wall minutes of this call's training process (``None`` when a finished
    run was reused) and what this call did: ``trained`` (from step 0), ``resumed`` or ``reused``."""
    run_dir = run_root / variant.run_name
    if (run_dir / "hf" / "config.json").is_file():
        check_reusable(run_dir, requested_steps(trainer_args(data_dir, run_root, train_steps, variant, False),
                                                VLA_TYPE))
        print(f"[2/4] reusing the trained VLA in {run_dir / 'hf'}")
        return run_dir, training_loop_minutes(run_dir / "metrics.jsonl"), None, "reused"
    resumed = (run_dir / "checkpoints").is_dir() and any((run_dir / "checkpoints").iterdir())
    cmd = [*TRAINER_COMMAND, *trainer_args(data_dir, run_root, train_steps, variant, resumed)]
    print("[2/4] training:", " ".join(cmd[1:]))
    start = time.perf_counter()
    subprocess.run(cmd, check=True)
    return (run_dir, training_loop_minutes(run_dir / "metrics.jsonl"), (time.perf_counter() - start) / 60,
            "resumed" if resumed else "trained")


def run_trainer(argv: Sequence[str] | None = None) -> Path:
    """The trainer's command line (``vla_scripts/train.py``'s): draccus flags, then
    :func:`~prismatic.training.train.train`."""
    import logging

    import draccus

    from prismatic.training.train import TrainConfig, train

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    logging.getLogger("absl").setLevel(logging.WARNING)  # tfds's "Load dataset info from ..." per dataset read
    return train(draccus.parse(TrainConfig, args=None if argv is None else list(argv)))


if __name__ == "__main__":
    run_trainer()
