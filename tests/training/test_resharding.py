"""Resuming on another number of ranks, the parts that need no torchrun: the global batch kept or the flags to pass,
old checkpoints refused before any work, and the run's resume history (the runs themselves:
test_train_distributed.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from prismatic.training import resharding
from prismatic.training.checkpointing import FORMAT, TRAINER_STATE


def test_the_accumulation_keeps_the_global_batch_or_the_error_says_what_to_pass() -> None:
    assert resharding.batch_split(16, 4, 2) == 2
    assert resharding.batch_split(16, 4, 1) == 4  # half the ranks: twice the accumulation
    with pytest.raises(ValueError, match=r"pass --vla.per_device_batch_size 4 \(accumulation 4 follows\)"):
        resharding.batch_split(16, 5, 1)
    with pytest.raises(ValueError, match=r"pass --vla.per_device_batch_size 6 \(accumulation 2 follows\)"):
        resharding.batch_split(24, 8, 2)
    with pytest.raises(ValueError, match=r"not a multiple of 3: run on a number of ranks that divides it \(1, 2, 4, 8"):
        resharding.batch_split(16, 4, 3)


def _checkpoint(tmp_path: Path, **state: object) -> Path:
    step = tmp_path / "step-0000006"
    (step / "dcp").mkdir(parents=True)
    (step / "dcp" / ".metadata").write_bytes(b"")
    (step / TRAINER_STATE).write_text(json.dumps({"format": FORMAT, "step": 6, "trainable_only": False, **state}))
    return step


def test_a_checkpoint_without_a_data_position_resumes_only_on_its_own_world_size(tmp_path: Path) -> None:
    old = _checkpoint(tmp_path, world_size=2)
    assert resharding.check_resumable(old, 2)["world_size"] == 2
    with pytest.raises(ValueError, match="resume it on 2 ranks once"):
        resharding.check_resumable(old, 1)
    new = _checkpoint(tmp_path / "new", world_size=2, data_position={"generation": 0, "consumed": {"a": 96}})
    assert resharding.check_resumable(new, 1)["step"] == 6


def test_each_resume_is_appended_to_the_run_config_history(tmp_path: Path) -> None:
    assert resharding.read_history(tmp_path) == []
    (tmp_path / "run_config.json").write_text(json.dumps({"seed": 7}))
    resharding.record_resume(tmp_path, [], step=6, before=2, after=1, accumulation=4)
    first = resharding.read_history(tmp_path)
    (tmp_path / "run_config.json").write_text(json.dumps({"seed": 7}))  # the next start rewrites the config
    resharding.record_resume(tmp_path, first, step=8, before=1, after=1, accumulation=4)
    saved = json.loads((tmp_path / "run_config.json").read_text())
    assert saved["seed"] == 7
    assert [(h["step"], h["world_size_before"], h["world_size_after"], h["accumulation"]) for h in saved["history"]] \
        == [(6, 2, 1, 4), (8, 1, 1, 4)]
