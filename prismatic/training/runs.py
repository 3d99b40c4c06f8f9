"""Run directories: the saved run config, the resume checks, and exporting a run to the released HF layout."""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path
from typing import Any

import torch
from torch.distributed.checkpoint.state_dict import StateDictOptions, get_model_state_dict, set_model_state_dict

from prismatic.conf.vla import VLAConfig
from prismatic.models.checkpoint import load_checkpoint, save_checkpoint
from prismatic.models.materialize import build_vla
from prismatic.training.checkpointing import CheckpointManager, SafeReader, safe_load
from prismatic.training.ema import EMA_KEY
from prismatic.training.fast_setup import run_fast_tokenizer
from prismatic.training.model_init import (
    vla_fields,
    parse_dtype,
    reset_nonpersistent_buffers,
    starting_config,
    with_stage,
)
from prismatic.util.jsonable import to_jsonable
from prismatic.vla.policy_settings import PolicySettings

_log = logging.getLogger(__name__)

RUN_CONFIG = "run_config.json"
#: VLA fields a resumed run may change (they only decide when to stop or how often to save, or, for the per-device
#: batch, how the same global batch is split: a resume on another number of ranks may need another)
RESUMABLE_CHANGES = {"max_steps", "epochs", "target_action_accuracy", "accuracy_window", "execute_steps",
                     "per_device_batch_size"}
#: action encodings whose last dimension is SPEC §3's absolute gripper (1 = open, 0 = closed)
ABSOLUTE_GRIPPER_ENCODINGS = ("EEF_POS", "EEF_POS_GRIPPER")


def gripper_convention(dataset_names: list[str]) -> str:
    """The gripper convention of the mixture's standardized actions: SPEC §3's absolute one for end-effector
    datasets (and for datasets this process has not registered), ``raw`` when any dataset is of another encoding."""
    from prismatic.vla.datasets.oxe.registry import OXE_DATASET_CONFIGS

    encodings = {getattr(OXE_DATASET_CONFIGS.get(n, {}).get("action_encoding"), "name", "EEF_POS")
                 for n in dataset_names}
    return "absolute_open_1" if encodings <= set(ABSOLUTE_GRIPPER_ENCODINGS) else "raw"


def training_policy_settings(vla: VLAConfig, image_size: int, dataset_names: list[str],
                             recorded: dict[str, tuple[int, int] | None] | None = None) -> PolicySettings:
    """What a run of ``vla`` on these datasets implies for acting (written into the run dir and every export);
    ``recorded``: each camera's stored frame size (``pipeline.dataset.recorded_frame_sizes``)."""
    return PolicySettings.from_training(
        camera_views=vla.camera_views, image_size=image_size, image_aug=vla.image_aug, proprio_dim=vla.proprio_dim,
        action_head=vla.action_head, action_chunk=vla.action_chunk, execute_steps=vla.execute_steps,
        dataset_names=dataset_names, gripper=gripper_convention(dataset_names), recorded=recorded)


def save_run_config(run_dir: Path, cfg: Any) -> None:
    (run_dir / RUN_CONFIG).write_text(json.dumps(to_jsonable(dataclasses.asdict(cfg)), indent=2) + "\n")


def check_resume_compatible(run_dir: Path, cfg: Any) -> None:
    """A resumed run must train the same experiment; only stopping criteria may change."""
    saved_file = run_dir / RUN_CONFIG
    if not saved_file.is_file():
        raise FileNotFoundError(f"cannot resume: {saved_file} is missing (was {run_dir} made by vla_scripts/train.py?)")
    saved = json.loads(saved_file.read_text())
    now = to_jsonable(dataclasses.asdict(cfg))
    diffs = {k: (saved["vla"].get(k), v) for k, v in now["vla"].items()
             if k not in RESUMABLE_CHANGES and saved["vla"].get(k) != v}
    for key in ("data_root_dir", "pretrained_checkpoint", "seed", "dataset_modules"):
        if saved.get(key) != now.get(key):
            diffs[key] = (saved.get(key), now.get(key))
    if diffs:
        listed = ", ".join(f"{k}: saved {a!r}, now {b!r}" for k, (a, b) in sorted(diffs.items()))
        raise ValueError(f"cannot resume {run_dir}: the config differs from the saved run ({listed}); "
                         f"start a new --run_id or restore these values")


#: which weights a run's export holds: its moving average when it kept one (else the last), or the last weights
EXPORT_WEIGHTS = ("auto", "ema", "last")


def averaged_names(checkpoint: Path) -> set[str]:
    """Names of the parameters whose moving average ``checkpoint`` holds (empty for a run without one)."""
    keys = SafeReader(str(checkpoint / "dcp")).read_metadata().state_dict_metadata
    prefix = EMA_KEY + "."
    return {k[len(prefix):] for k in keys if k.startswith(prefix)}


def export_run(run_dir: Path, out_dir: Path, checkpoint: Path | None = None, overwrite: bool = False,
               dtype: str = "bf16", weights: str = "auto") -> Path:
    """The latest (or given) sharded checkpoint of ``run_dir`` as a released-layout directory in ``dtype``, LoRA
    merged, with the run's moving average of the weights in place of the last ones when it kept one (``weights``:
    auto | ema | last). Holds one copy of the model: a skeleton allocated in ``dtype`` that DCP fills in place
    (with the starting checkpoint's frozen base under it when the run saved only its adapters), then the average
    over the parameters it covers."""
    if weights not in EXPORT_WEIGHTS:
        raise ValueError(f"unknown export weights {weights!r}; choose one of {EXPORT_WEIGHTS}")
    saved = json.loads((run_dir / RUN_CONFIG).read_text())
    vla = VLAConfig.named(saved["vla"]["vla_id"])
    vla = dataclasses.replace(vla, **{k: v for k, v in saved["vla"].items() if k != "vla_id"})
    checkpoint = checkpoint or CheckpointManager(run_dir).latest()
    if checkpoint is None:
        raise FileNotFoundError(f"{run_dir} has no complete checkpoint under checkpoints/ to export")
    state = CheckpointManager.read_trainer_state(checkpoint)
    averaged = averaged_names(checkpoint) if weights != "last" else set()
    if weights == "ema" and not averaged:
        raise ValueError(f"{checkpoint} holds no moving average of the weights (the run had no --vla.ema_decay); "
                         f"export its last weights with weights='last' (scripts/export_hf.py --weights last)")
    out_dtype = parse_dtype(dtype) or torch.float32
    pretrained = Path(saved["pretrained_checkpoint"]) if saved.get("pretrained_checkpoint") else None
    config, processor = starting_config(vla, pretrained, saved.get("tokenizer_path"))
    if state["trainable_only"]:
        if pretrained is None:
            raise ValueError(f"{checkpoint} holds only trainable weights but the run names no pretrained_checkpoint")
        model, _ = load_checkpoint(pretrained, dtype=out_dtype, **vla_fields(vla))
        model = with_stage(model, vla, out_dtype)
    else:
        model = with_stage(build_vla(config, device="meta"), vla, out_dtype)
        model.to_empty(device="cpu")
        reset_nonpersistent_buffers(model, torch.device("cpu"))
    options = StateDictOptions(ignore_frozen_params=state["trainable_only"])
    loaded = {"model": get_model_state_dict(model, options=options)}
    safe_load(loaded, checkpoint / "dcp", no_dist=True)  # this process alone, even inside a group
    set_model_state_dict(model, loaded["model"], options=StateDictOptions(strict=not state["trainable_only"],
                                                                           ignore_frozen_params=state["trainable_only"]))
    del loaded
    if averaged:
        params = dict(model.named_parameters())
        missing = sorted(averaged - set(params))
        if missing:
            raise ValueError(f"{checkpoint}'s moving average names parameters this model lacks ({missing[:3]}...); "
                             f"export with the version of the code that trained it, or with --weights last")
        # loaded into the parameters themselves, so tied weights get the average once, through their one storage
        safe_load({EMA_KEY: {n: params[n].data for n in averaged}}, checkpoint / "dcp", no_dist=True)
        _log.info("exported the moving average (decay %s) of %d parameter tensors", state.get("ema_decay"),
                  len(averaged))
    if vla.stage == "lora":
        model = model.merge_and_unload()
    model = model.to(out_dtype)
    model.config.dtype = out_dtype
    stats = json.loads((run_dir / "dataset_statistics.json").read_text())
    model.norm_stats = {**model.norm_stats, **stats}
    model.config.norm_stats = model.norm_stats
    if vla.action_head == "fast":  # the tokenizer the run fitted at start-up (training/fast_setup.py)
        model.config.fast_tokenizer = run_fast_tokenizer(run_dir)
    # the frame sizes the trainer read off the data at its start (the data need not be here to export)
    at_start = PolicySettings.load(run_dir)
    recorded = {c.name: c.recorded for c in at_start.cameras} if at_start is not None else None
    settings = training_policy_settings(vla, int(model.config.image_sizes[0]), list(stats), recorded)
    return save_checkpoint(model.eval(), processor, out_dir, overwrite=overwrite, policy_settings=settings)
