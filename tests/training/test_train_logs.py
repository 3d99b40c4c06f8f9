"""A training run's log, written to a pipe as on a cluster or in CI, is readable: a few progress lines, no
carriage-returned redraws, no TensorFlow start-up notices, and the run's own INFO lines."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets

ROOT = Path(__file__).resolve().parents[2]
PROGRESS_LINE = re.compile(r"\[\d\d:\d\d[<,]")  # tqdm's elapsed-time stamp, on every progress line


def test_a_training_log_in_a_pipe_has_a_few_status_lines_and_no_start_up_noise(tmp_path) -> None:
    data = tmp_path / "data"
    write_tiny_datasets(data, episodes=4, steps=8, size=64, seed=0, which=("bridge_orig",))
    cmd = [sys.executable, str(ROOT / "vla_scripts/train.py"), "--vla.type", "tiny+mx-tiny-bridge", "--vla.max_steps",
           "5", "--data_root_dir", str(data), "--run_root_dir", str(tmp_path / "runs"), "--run_id", "logs",
           "--wandb", "false", "--export_at_end", "false", "--data_threads", "1"]
    # the library's own defaults, not the test session's (conftest.py quiets TensorFlow for the whole session)
    env = {k: v for k, v in os.environ.items()
           if k not in ("TF_CPP_MIN_LOG_LEVEL", "TF_ENABLE_ONEDNN_OPTS", "PRISMATIC_PROGRESS_INTERVAL")}
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=600,
                          env={**env, "OMP_NUM_THREADS": "1"})
    err = proc.stderr
    assert proc.returncode == 0, err[-3000:]

    assert "\r" not in err
    for noise in ("I0000", "oneDNN", "absl::InitializeLog", "absl: Load dataset info", "Generating train examples",
                  "returned a view tensor"):
        assert noise not in err, noise
    progress = [line for line in err.splitlines() if PROGRESS_LINE.search(line)]
    assert 2 <= len(progress) <= 6, progress  # training: start and end (a 30 s interval); statistics, if computed
    assert progress[-1].startswith("logs: 5/5 (100%)") and "loss=" in progress[-1], progress
    assert re.search(r"train: logs: \d+ params", err)  # the trainer's own INFO lines stay
