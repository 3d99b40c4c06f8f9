"""Sharded training checkpoints: ``RUN_DIR/checkpoints/step-XXXXXXX/``.

One step directory holds

- ``dcp/``: the model and optimizer through ``torch.distributed.checkpoint`` (DCP), and the weights' moving average
  when the run keeps one (``ema.*``, prismatic.training.ema). Each rank writes and reads only its own shards
  (``__{rank}_0.distcp``; rank 0 adds ``.metadata``). LoRA runs leave the frozen base out.
- ``rank-XXXXX.json`` and ``rank-XXXXX.pt``: what differs per rank: the position of its data stream and the
  Python / NumPy RNG (JSON), the torch CPU RNG and the RNG of its own accelerator (tensors only, so they load with
  ``weights_only=True``: no pickle from a run directory is ever executed).
- ``trainer_state.json``: what all ranks share: step, scheduler, world size, format version, and the data
  stream's position in a form that does not depend on the number of ranks (``data_position``: samples of each
  dataset the job consumed; prismatic.vla.datasets.stream_position).

A checkpoint loads on any number of ranks: DCP reshards the model, optimizer and average at load, each rank reading
only the slices of its own shards. On the world size that wrote it every rank also gets back its data offset and
RNG (the exact resume); on another, :meth:`CheckpointManager.load` returns no rank state and the trainer re-deals
the data stream from ``data_position`` (prismatic.training.resharding).

Every rank writes into ``.step-XXXXXXX.tmp`` (all ranks must see one file system, as on any cluster with shared
storage); after every file is fsynced and every rank has arrived, rank 0 renames it, so a crash or a kill mid-save
leaves only a temporary directory, which the next run removes: the latest complete checkpoint stays loadable.
"""

from __future__ import annotations

import json
import os
import pickle
import random
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
import torch.distributed.checkpoint as dcp
import torch.nn as nn
from torch.distributed.checkpoint._traverse import set_element
from torch.distributed.checkpoint.default_planner import DefaultLoadPlanner
from torch.distributed.checkpoint.metadata import StorageMeta
from torch.distributed.checkpoint.state_dict import (
    StateDictOptions,
    get_model_state_dict,
    get_optimizer_state_dict,
    set_model_state_dict,
    set_optimizer_state_dict,
)

STEP_DIR = re.compile(r"^step-(\d{7})$")
FORMAT = "dcp-1"
TRAINER_STATE = "trainer_state.json"


def rank() -> int:
    return dist.get_rank() if dist.is_initialized() else 0


def world_size() -> int:
    return dist.get_world_size() if dist.is_initialized() else 1


def barrier() -> None:
    if dist.is_initialized():
        dist.barrier()


# === Per-rank RNG: plain containers and tensors only ===
def rng_state(device: torch.device | None = None) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """``(json_part, tensor_part)``: Python and NumPy RNG as lists; torch's CPU RNG and this rank's device RNG."""
    py_version, py_state, py_gauss = random.getstate()
    np_name, np_keys, np_pos, np_has_gauss, np_gauss = np.random.get_state()
    json_part = {"python": [py_version, list(py_state), py_gauss],
                 "numpy": [np_name, np.asarray(np_keys).tolist(), int(np_pos), int(np_has_gauss), float(np_gauss)]}
    tensors = {"torch": torch.get_rng_state()}
    if device is not None and device.type == "cuda":
        tensors["cuda"] = torch.cuda.get_rng_state(device)  # this rank's GPU only
    return json_part, tensors


def set_rng_state(json_part: dict[str, Any], tensors: dict[str, torch.Tensor], device: torch.device | None = None) -> None:
    version, state, gauss = json_part["python"]
    random.setstate((version, tuple(state), gauss))
    name, keys, pos, has_gauss, np_gauss = json_part["numpy"]
    np.random.set_state((name, np.asarray(keys, dtype=np.uint32), pos, has_gauss, np_gauss))
    torch.set_rng_state(tensors["torch"])
    if device is not None and device.type == "cuda" and "cuda" in tensors:
        torch.cuda.set_rng_state(tensors["cuda"], device)


def load_tensors(path: Path) -> dict[str, torch.Tensor]:
    """``torch.load(weights_only=True)`` with an error that says what a refused file means."""
    try:
        return torch.load(path, weights_only=True, map_location="cpu")
    except Exception as exc:  # the unpickler refuses anything but tensors and plain containers
        raise ValueError(f"{path} holds more than tensors and plain containers and is not loaded (a pickled object "
                         f"in a run directory could run code); re-create the checkpoint with this version "
                         f"of the trainer ({exc.__class__.__name__}: {str(exc).splitlines()[0][:200]})") from exc


#: the few other globals DCP metadata refers to (a layout by name, the checkpoint's path, containers)
_HARMLESS = {("torch.serialization", "_get_layout"), ("pathlib", "PosixPath"), ("pathlib", "WindowsPath"),
             ("collections", "OrderedDict"), ("builtins", "set"), ("builtins", "frozenset")}


class _MetadataUnpickler(pickle.Unpickler):
    """DCP's ``.metadata`` is a pickle; this reads it admitting only DCP's own classes and torch's sizes and dtypes,
    so a crafted file cannot call anything."""

    def find_class(self, module: str, name: str) -> Any:
        obj = super().find_class(module, name)
        if module.startswith("torch.distributed.checkpoint.") and isinstance(obj, type):
            return obj
        if module == "torch" and (obj is torch.Size or isinstance(obj, (torch.dtype, torch.layout, torch.memory_format))):
            return obj
        if (module, name) in _HARMLESS:
            return obj
        raise pickle.UnpicklingError(f"{module}.{name} is not allowed in a checkpoint's metadata")


class SafeReader(dcp.FileSystemReader):
    """A DCP reader that refuses anything but checkpoint metadata in ``.metadata`` (see :class:`_MetadataUnpickler`)."""

    def read_metadata(self, *args: Any, **kwargs: Any) -> Any:
        path = self._get_metadata_path(kwargs.get("rank"))
        try:
            with self.fs.create_stream(path, "rb") as f:
                metadata = _MetadataUnpickler(f).load()
        except pickle.UnpicklingError as exc:
            raise ValueError(f"{path} is not a checkpoint's metadata ({exc}); it is not loaded: a pickled object in "
                             f"a run directory could run code. Re-create the checkpoint with this trainer") from exc
        if getattr(metadata, "storage_meta", None) is None:
            metadata.storage_meta = StorageMeta()
        metadata.storage_meta.load_id = self.load_id
        return metadata


class SafeLoadPlanner(DefaultLoadPlanner):
    """Non-tensor entries (optimizer hyper-parameters) load with ``weights_only=True``."""

    def load_bytes(self, read_item: Any, value: Any) -> None:
        loaded = torch.load(value, weights_only=True)
        if self.flatten_state_dict:
            set_element(self.original_state_dict, self.mappings[read_item.dest_index.fqn], loaded)
        else:
            self.state_dict[read_item.dest_index.fqn] = loaded


def safe_load(state: dict[str, Any], path: Path, no_dist: bool = False) -> None:
    """``dcp.load`` of the checkpoint at ``path`` into ``state`` with no pickle executed."""
    SafeReader(str(path)).read_metadata()  # refused here, with its own error, not wrapped in DCP's collective one
    dcp.load(state, storage_reader=SafeReader(str(path)), planner=SafeLoadPlanner(), no_dist=no_dist)


def _fsync_tree(path: Path) -> None:
    for p in sorted(path.rglob("*")):
        if p.is_file():
            with open(p, "rb") as f:
                os.fsync(f.fileno())
    _fsync_dir(path)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def model_optimizer_state(model: nn.Module, optimizer: torch.optim.Optimizer | None, trainable_only: bool,
                          extra: dict[str, dict[str, torch.Tensor]] | None = None) -> dict[str, Any]:
    """This rank's shards of the model (without frozen parameters when ``trainable_only``) and optimizer, and of
    ``extra`` tensors (the EMA's shadows), which DCP saves as they are and loads into in place."""
    options = StateDictOptions(ignore_frozen_params=trainable_only)
    state: dict[str, Any] = {"model": get_model_state_dict(model, options=options)}
    if optimizer is not None:
        state["optim"] = get_optimizer_state_dict(model, optimizer, options=options)
    for key, tensors in (extra or {}).items():
        if key in state:
            raise ValueError(f"extra checkpoint state may not be named {key!r}")
        state[key] = tensors
    return state


class CheckpointManager:
    def __init__(self, run_dir: Path, keep_last: int = 2) -> None:
        if keep_last < 1:
            raise ValueError(f"keep_last must be >= 1, got {keep_last}")
        self.dir = Path(run_dir) / "checkpoints"
        self.keep_last = keep_last

    def complete(self) -> list[Path]:
        """Completed checkpoints, oldest first."""
        if not self.dir.is_dir():
            return []
        return sorted(p for p in self.dir.iterdir() if p.is_dir() and STEP_DIR.match(p.name))

    def latest(self) -> Path | None:
        done = self.complete()
        return done[-1] if done else None

    def remove_partial(self) -> None:
        """Delete temporary directories that an interrupted save left behind (main rank; others wait)."""
        if rank() == 0 and self.dir.is_dir():
            for p in self.dir.glob(".step-*.tmp"):
                shutil.rmtree(p, ignore_errors=True)
        barrier()

    def save(self, step: int, model: nn.Module, optimizer: torch.optim.Optimizer, trainer_state: dict[str, Any],
             rank_state: dict[str, Any], device: torch.device | None = None, trainable_only: bool = False,
             extra: dict[str, dict[str, torch.Tensor]] | None = None) -> Path:
        """Write one checkpoint (collective: every rank calls it) and prune to the last ``keep_last``."""
        final = self.dir / f"step-{step:07d}"
        tmp = self.dir / f".{final.name}.tmp"
        if rank() == 0:
            shutil.rmtree(tmp, ignore_errors=True)
            tmp.mkdir(parents=True)
        barrier()
        dcp.save(model_optimizer_state(model, optimizer, trainable_only, extra), checkpoint_id=str(tmp / "dcp"))
        me = rank()
        rng_json, rng_tensors = rng_state(device)
        (tmp / f"rank-{me:05d}.json").write_text(json.dumps({"rank": me, **rank_state, "rng": rng_json}))
        torch.save(rng_tensors, tmp / f"rank-{me:05d}.pt")
        if me == 0:
            state = {"format": FORMAT, "step": step, "world_size": world_size(), "trainable_only": trainable_only,
                     **trainer_state}
            (tmp / TRAINER_STATE).write_text(json.dumps(state, indent=2))
        barrier()  # every rank's files are in place
        if me == 0:
            _fsync_tree(tmp)
            shutil.rmtree(final, ignore_errors=True)
            os.replace(tmp, final)
            _fsync_dir(self.dir)
            for old in self.complete()[: -self.keep_last]:
                shutil.rmtree(old, ignore_errors=True)
        barrier()
        return final

    @staticmethod
    def read_trainer_state(path: Path) -> dict[str, Any]:
        """The shared part of a checkpoint, with a clear error for an incomplete or old-format directory."""
        state_file = path / TRAINER_STATE
        if not state_file.is_file() or not (path / "dcp" / ".metadata").is_file():
            raise FileNotFoundError(f"checkpoint {path} is incomplete: it needs {TRAINER_STATE} and dcp/.metadata")
        state = json.loads(state_file.read_text())
        if state.get("format") != FORMAT:
            raise ValueError(f"checkpoint {path} has format {state.get('format')!r}, this trainer reads {FORMAT!r} "
                             f"(sharded DCP); export it with the version that wrote it, or start a new run")
        return state

    @staticmethod
    def load(path: Path, model: nn.Module, optimizer: torch.optim.Optimizer | None,
             device: torch.device | None = None, extra: dict[str, dict[str, torch.Tensor]] | None = None
             ) -> tuple[dict[str, Any], dict[str, Any] | None]:
        """Load this rank's shards into ``model`` / ``optimizer`` / ``extra``, resharded when the checkpoint was
        written on another number of ranks, and restore this rank's RNG when it was not (collective).

        Returns ``(trainer_state, rank_state)``, ``rank_state`` None on another world size (no rank's offset
        applies there); the caller restores the scheduler and the data stream from them.
        """
        trainer_state = CheckpointManager.read_trainer_state(path)
        trainable_only = trainer_state["trainable_only"]
        state = model_optimizer_state(model, optimizer, trainable_only, extra)
        safe_load(state, path / "dcp")
        set_model_state_dict(model, state["model"], options=StateDictOptions(strict=not trainable_only,
                                                                             ignore_frozen_params=trainable_only))
        if optimizer is not None:
            set_optimizer_state_dict(model, optimizer, state["optim"],
                                     options=StateDictOptions(ignore_frozen_params=trainable_only))
        if trainer_state["world_size"] != world_size():
            return trainer_state, None
        me = rank()
        rank_state = json.loads((path / f"rank-{me:05d}.json").read_text())
        set_rng_state(rank_state.pop("rng"), load_tensors(path / f"rank-{me:05d}.pt"), device)
        return trainer_state, rank_state
