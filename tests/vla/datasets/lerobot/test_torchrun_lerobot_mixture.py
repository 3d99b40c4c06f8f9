"""A mixture of an RLDS and a LeRobot dataset (AV1 videos in shared files) trains under ``torchrun
--nproc_per_node 2`` and resumes exactly: 2 steps + a resume to 4 give the 4 losses of a straight run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from repo_scripts import free_port

ROOT = Path(__file__).resolve().parents[4]
MODULE = """
from prismatic.vla.datasets.lerobot import identity_transform, register_lerobot_dataset
from prismatic.vla.datasets.oxe import register_mixture
register_lerobot_dataset("bridge_lerobot", root={root!r}, cameras={{"primary": "observation.images.image_0"}},
                         state=["observation.state"], transform=identity_transform, overwrite=True)
register_mixture("bridge_rlds_and_lerobot", [("bridge_orig", 1.0), ("bridge_lerobot", 1.0)], overwrite=True)
"""


def torchrun(data: Path, runs: Path, run_id: str, module: Path, *args: str) -> list[dict]:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_port", str(free_port()),
           str(ROOT / "vla_scripts/train.py"), "--vla.type", "tiny+mx-tiny-mix", "--vla.data_mix",
           "bridge_rlds_and_lerobot", "--data_root_dir", str(data), "--run_root_dir", str(runs), "--run_id", run_id,
           "--wandb", "false", "--data_threads", "1", "--torch_threads", "1", "--save_interval", "2",
           "--dataset_modules", f"[{module}]", *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        _, err = proc.communicate(timeout=600)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    assert proc.returncode == 0, err[-5000:]
    return [json.loads(line) for line in (runs / run_id / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_rlds_plus_lerobot_mixture_trains_on_two_ranks_and_resumes_exactly(tmp_path: Path) -> None:
    from prismatic.vla.datasets.convert_formats import rlds_to_lerobot
    from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets

    data = tmp_path / "data"
    write_tiny_datasets(data, episodes=6, steps=8, size=64, seed=0, which=("bridge_orig",))
    rlds_to_lerobot(data, "bridge_orig", tmp_path / "bridge_lerobot", fps=5, video_codec="av1",
                    episodes_per_video_file=4)
    module = tmp_path / "lerobot_mix.py"
    module.write_text(MODULE.format(root=str(tmp_path / "bridge_lerobot")))
    runs = tmp_path / "runs"
    straight = torchrun(data, runs, "straight", module, "--vla.max_steps", "4")
    assert [r["step"] for r in straight] == [1, 2, 3, 4]
    assert {"bridge_orig/samples", "bridge_lerobot/samples"} <= set().union(*straight)
    torchrun(data, runs, "resumed", module, "--vla.max_steps", "2")
    resumed = torchrun(data, runs, "resumed", module, "--vla.max_steps", "4", "--resume", "true")
    assert [r["step"] for r in resumed] == [1, 2, 3, 4]
    np.testing.assert_allclose([r["loss"] for r in resumed], [r["loss"] for r in straight], rtol=0, atol=1e-6)
