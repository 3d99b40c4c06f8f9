"""Run directories and the pieces of a training run that are not the loop itself: building the model (from a
named config or a checkpoint), the resume checks, and exporting a run to the released HF layout."""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path
from typing import Any

import torch

from prismatic.conf.models import ModelConfig
from prismatic.conf.vla import VLAConfig
from prismatic.models.checkpoint import load_checkpoint, save_checkpoint
from prismatic.models.modeling_prismatic import OpenVLAForActionPrediction
from prismatic.models.processing_prismatic import PrismaticProcessor
from prismatic.models.materialize import build_processor, build_tokenizer, build_vla, vla_config
from prismatic.training.checkpointing import CheckpointManager
from prismatic.training.stages import LoRAConfig, apply_stage

_log = logging.getLogger(__name__)

RUN_CONFIG = "run_config.json"
#: VLA fields a resumed run may change (they only decide when to stop or how often to save)
RESUMABLE_CHANGES = {"max_steps", "epochs", "target_action_accuracy", "accuracy_window"}


def build_model(vla: VLAConfig, pretrained_checkpoint: Path | None, tokenizer_path: str | None = None,
                quantize_4bit: bool = False) -> tuple[OpenVLAForActionPrediction, PrismaticProcessor]:
    """The starting model: a released-layout checkpoint when given, else ``vla.base_vlm`` with random weights."""
    if pretrained_checkpoint is not None:
        kwargs: dict[str, Any] = {}
        if quantize_4bit:
            from transformers import BitsAndBytesConfig

            kwargs = {"quantization_config": BitsAndBytesConfig(load_in_4bit=True, bnb_4bit_compute_dtype=torch.bfloat16),
                      "device_map": {"": torch.cuda.current_device()}}
        model, processor = load_checkpoint(pretrained_checkpoint, dtype=torch.float32, **kwargs)
        return model, processor
    model_cfg = ModelConfig.named(vla.base_vlm)
    tokenizer = build_tokenizer(model_cfg, tokenizer_path)
    config = vla_config(model_cfg, norm_stats={}, tokenizer=tokenizer)
    _log.warning("no --pretrained_checkpoint: %s starts from random weights", vla.base_vlm)
    return build_vla(config), build_processor(config, tokenizer)


def lora_config(vla: VLAConfig) -> LoRAConfig:
    return LoRAConfig(rank=vla.lora_rank, alpha=vla.lora_alpha, dropout=vla.lora_dropout)


def save_run_config(run_dir: Path, cfg: Any) -> None:
    (run_dir / RUN_CONFIG).write_text(json.dumps(_jsonable(dataclasses.asdict(cfg)), indent=2) + "\n")


def check_resume_compatible(run_dir: Path, cfg: Any) -> None:
    """A resumed run must train the same experiment; only stopping criteria may change."""
    saved_file = run_dir / RUN_CONFIG
    if not saved_file.is_file():
        raise FileNotFoundError(f"cannot resume: {saved_file} is missing (was {run_dir} made by vla_scripts/train.py?)")
    saved = json.loads(saved_file.read_text())
    now = _jsonable(dataclasses.asdict(cfg))
    diffs = {k: (saved["vla"].get(k), v) for k, v in now["vla"].items()
             if k not in RESUMABLE_CHANGES and saved["vla"].get(k) != v}
    for key in ("data_root_dir", "pretrained_checkpoint", "seed", "dataset_modules"):
        if saved.get(key) != now.get(key):
            diffs[key] = (saved.get(key), now.get(key))
    if diffs:
        listed = ", ".join(f"{k}: saved {a!r}, now {b!r}" for k, (a, b) in sorted(diffs.items()))
        raise ValueError(f"cannot resume {run_dir}: the config differs from the saved run ({listed}); "
                         f"start a new --run_id or restore these values")


def export_run(run_dir: Path, out_dir: Path, checkpoint: Path | None = None, overwrite: bool = False) -> Path:
    """The latest (or given) checkpoint of ``run_dir`` as a released-layout directory, LoRA merged."""
    saved = json.loads((run_dir / RUN_CONFIG).read_text())
    vla = VLAConfig.named(saved["vla"]["vla_id"])
    vla = dataclasses.replace(vla, **{k: v for k, v in saved["vla"].items() if k != "vla_id"})
    checkpoint = checkpoint or CheckpointManager(run_dir).latest()
    if checkpoint is None:
        raise FileNotFoundError(f"{run_dir} has no complete checkpoint under checkpoints/ to export")
    pretrained = Path(saved["pretrained_checkpoint"]) if saved.get("pretrained_checkpoint") else None
    model, processor = build_model(vla, pretrained, saved.get("tokenizer_path"))
    model = apply_stage(model, vla.stage, lora_config(vla))
    state = torch.load(checkpoint / "model.pt", weights_only=True)
    missing, unexpected = model.load_state_dict(state, strict=vla.stage != "lora")
    if unexpected:
        raise ValueError(f"checkpoint {checkpoint} does not match the model: unexpected keys {unexpected[:5]}")
    if vla.stage == "lora":
        model = model.merge_and_unload()
    stats = json.loads((run_dir / "dataset_statistics.json").read_text())
    model.norm_stats = {**model.norm_stats, **stats}
    model.config.norm_stats = model.norm_stats
    return save_checkpoint(model.eval(), processor, out_dir, overwrite=overwrite)


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value
