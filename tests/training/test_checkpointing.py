"""Sharded checkpoints in a world of one: keep the last K, atomic step directories, clear errors, RNG round trip,
and no pickles executed from a run directory. (Two ranks: test_train_distributed.py.)"""

from __future__ import annotations

import json
import random

import numpy as np
import pytest
import torch
import torch.nn as nn

from prismatic.training import distributed
from prismatic.training.checkpointing import CheckpointManager, load_tensors, rng_state, set_rng_state


def model_and_optimizer(value: float) -> tuple[nn.Module, torch.optim.Optimizer]:
    distributed.init_distributed()
    model = nn.Linear(3, 2)
    with torch.no_grad():
        model.weight.fill_(value)
    optimizer = torch.optim.AdamW(model.parameters(), lr=0.1)
    model(torch.ones(1, 3)).sum().backward()
    optimizer.step()
    return model, optimizer


def save(manager: CheckpointManager, step: int):
    model, optimizer = model_and_optimizer(float(step))
    return manager.save(step, model, optimizer, {"scheduler": {"last_epoch": step}}, {"data": {"samples": step}})


def test_keeps_the_last_k_and_resumes_model_optimizer_and_rank_state(tmp_path) -> None:
    manager = CheckpointManager(tmp_path, keep_last=2)
    for step in (10, 20, 30):
        save(manager, step)
    assert [p.name for p in manager.complete()] == ["step-0000020", "step-0000030"]
    saved, saved_opt = model_and_optimizer(30.0)
    model, optimizer = model_and_optimizer(0.0)
    trainer_state, rank_state = CheckpointManager.load(manager.latest(), model, optimizer)
    assert trainer_state["step"] == 30 and trainer_state["world_size"] == 1 and rank_state["data"] == {"samples": 30}
    assert torch.equal(model.weight, saved.weight)
    assert torch.equal(optimizer.state[model.weight]["exp_avg"], saved_opt.state[saved.weight]["exp_avg"])


def test_a_save_killed_midway_leaves_the_previous_checkpoint_latest(tmp_path, monkeypatch) -> None:
    import torch.distributed.checkpoint as dcp

    manager = CheckpointManager(tmp_path, keep_last=2)
    save(manager, 10)
    real = dcp.save

    def dying_save(*args, **kwargs):  # the shards are written, then the process dies before the rename
        real(*args, **kwargs)
        raise KeyboardInterrupt("killed")

    monkeypatch.setattr(dcp, "save", dying_save)
    with pytest.raises(KeyboardInterrupt):
        save(manager, 20)
    monkeypatch.setattr(dcp, "save", real)
    assert manager.latest().name == "step-0000010"
    assert (manager.dir / ".step-0000020.tmp").is_dir()
    manager.remove_partial()
    assert [p.name for p in manager.dir.iterdir()] == ["step-0000010"]
    model, optimizer = model_and_optimizer(0.0)
    assert CheckpointManager.load(manager.latest(), model, optimizer)[0]["step"] == 10


def test_incomplete_or_old_checkpoints_are_clear_errors(tmp_path) -> None:
    path = tmp_path / "checkpoints" / "step-0000001"
    path.mkdir(parents=True)
    (path / "trainer_state.json").write_text(json.dumps({"step": 1}))
    with pytest.raises(FileNotFoundError, match="incomplete"):
        CheckpointManager.read_trainer_state(path)
    (path / "dcp").mkdir()
    (path / "dcp" / ".metadata").write_bytes(b"")
    with pytest.raises(ValueError, match="format None"):
        CheckpointManager.read_trainer_state(path)


def test_rng_state_round_trips_through_json_and_tensors(tmp_path) -> None:
    json_part, tensors = rng_state()
    (tmp_path / "rng.json").write_text(json.dumps(json_part))
    torch.save(tensors, tmp_path / "rng.pt")
    a, b, c = torch.rand(3), np.random.rand(3), random.random()
    set_rng_state(json.loads((tmp_path / "rng.json").read_text()), load_tensors(tmp_path / "rng.pt"))
    assert torch.equal(torch.rand(3), a) and np.array_equal(np.random.rand(3), b) and random.random() == c


class Payload:
    def __reduce__(self):
        return (print, ("this would have run",))


def test_a_pickled_object_in_a_run_directory_is_refused(tmp_path) -> None:
    torch.save({"torch": torch.get_rng_state(), "evil": Payload()}, tmp_path / "rank-00000.pt")
    with pytest.raises(ValueError, match="holds more than tensors and plain containers"):
        load_tensors(tmp_path / "rank-00000.pt")


class Marker:
    """Unpickling this would create a file: the proof that code ran."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_a_crafted_dcp_metadata_file_is_refused_before_it_runs_code(tmp_path) -> None:
    import pickle

    manager = CheckpointManager(tmp_path, keep_last=2)
    step = save(manager, 10)
    marker = tmp_path / "ran"
    (step / "dcp" / ".metadata").write_bytes(pickle.dumps(Marker(str(marker))))
    model, optimizer = model_and_optimizer(0.0)
    with pytest.raises(ValueError, match="is not a checkpoint's metadata"):
        CheckpointManager.load(step, model, optimizer)
    assert not marker.exists()
