"""Training on LeRobot data: the same Meta-World demonstrations as RLDS and as LeRobot (converted, PNG frames) train
the tiny VLA to the same losses, and a mixture of the RLDS and the LeRobot copy trains in one process."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from prismatic.conf.vla import VLAConfig
from prismatic.training.train import TrainConfig, train

MODULE = "prismatic.eval.metaworld.lerobot_dataset"
STEPS = 20  # the issue: the first 20 steps equal to 1e-5


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    from prismatic.eval.metaworld.dataset import DATASET_NAME, write_dataset
    from prismatic.eval.metaworld.experts import expert_episodes
    from prismatic.eval.metaworld.lerobot_dataset import DATASET_NAME as LEROBOT_NAME
    from prismatic.vla.datasets.convert_formats import rlds_to_lerobot

    out = tmp_path_factory.mktemp("metaworld_twins")
    write_dataset(list(expert_episodes("button-press-topdown-v3", 3, seed=0, size=64)), out, size=64)
    rlds_to_lerobot(out, DATASET_NAME, out / LEROBOT_NAME, fps=80, video_codec=None)  # PNG: exact frames
    (out / "mix.py").write_text(
        "from prismatic.vla.datasets.oxe import register_mixture\n"
        "register_mixture('metaworld_both', [('metaworld_mt', 1.0), ('metaworld_mt_lerobot', 1.0)], overwrite=True)\n"
    )
    return out


def _run(data_dir: Path, runs: Path, run_id: str, data_mix: str, steps: int = STEPS) -> list[dict]:
    vla = dataclasses.replace(VLAConfig.named("tiny+mx-metaworld"), data_mix=data_mix, max_steps=steps,
                              global_batch_size=8, per_device_batch_size=8, shuffle_buffer_size=200, warmup_steps=2)
    cfg = TrainConfig(vla=vla, data_root_dir=data_dir, run_root_dir=runs, run_id=run_id, wandb=False, data_threads=1,
                      save_interval=1000, export_at_end=False, dataset_modules=[MODULE, str(data_dir / "mix.py")])
    run_dir = train(cfg)
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()], run_dir


def test_rlds_and_lerobot_copies_train_to_the_same_losses(data_dir: Path, tmp_path: Path) -> None:
    rlds, rlds_dir = _run(data_dir, tmp_path, "rlds", "metaworld_mt")
    lerobot, lerobot_dir = _run(data_dir, tmp_path, "lerobot", "metaworld_mt_lerobot")
    assert [r["step"] for r in lerobot] == list(range(1, STEPS + 1))
    diff = np.abs(np.subtract([r["loss"] for r in lerobot], [r["loss"] for r in rlds])).max()
    print(f"max |loss difference| over {STEPS} steps: {diff:.3g}")
    assert diff <= 1e-5, diff
    np.testing.assert_allclose([r["l1_loss"] for r in lerobot], [r["l1_loss"] for r in rlds], rtol=0, atol=1e-5)
    a = json.loads((rlds_dir / "dataset_statistics.json").read_text())["metaworld_mt"]
    b = json.loads((lerobot_dir / "dataset_statistics.json").read_text())["metaworld_mt_lerobot"]
    assert a == b


def test_a_mixture_of_rlds_and_lerobot_trains(data_dir: Path, tmp_path: Path) -> None:
    rows, run_dir = _run(data_dir, tmp_path, "mix", "metaworld_both", steps=2)
    assert [r["step"] for r in rows] == [1, 2] and all(np.isfinite(r["loss"]) for r in rows)
    assert set(json.loads((run_dir / "dataset_statistics.json").read_text())) == {"metaworld_mt",
                                                                                  "metaworld_mt_lerobot"}
    assert {"metaworld_mt/samples", "metaworld_mt_lerobot/samples"} <= set().union(*rows)
