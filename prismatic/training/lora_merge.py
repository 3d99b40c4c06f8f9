"""Merge LoRA adapters into their base and write the result in the released HF layout.

Two kinds of source:

- a training run directory of ours (``run_config.json`` + ``checkpoints/step-*/``): exported by
  :func:`prismatic.training.runs.export_run`, which merges LoRA itself;
- a peft adapter folder as ``PeftModel.save_pretrained`` writes it (``adapter_config.json`` +
  ``adapter_model.safetensors``), e.g. the reference OpenVLA fine-tuning script's ``adapter_dir``. Its base is
  ``base`` (a released-layout OpenVLA directory) or else ``adapter_config.json``'s ``base_model_name_or_path``
  when that is a local directory.

The merge is where fine-tuned OpenVLAs most often lose all their success without an error (openvla-oft#137,
#151): weights merged onto another base or in another dtype than the adapter was trained on, or the fine-tuning
run's ``dataset_statistics.json`` left behind so actions are un-normalized with the base's statistics. So the
adapter must match the base module for module and weight for weight (else a clear error), and an adapter folder's
own ``dataset_statistics.json`` wins over the base's.

Memory: the base is loaded once, directly in the merge dtype (bf16 by default: about 15 GB of CPU memory for the
7B model), and merged in place; there is one copy of the model in memory (plus the adapters, which are small).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import torch

from prismatic.models.checkpoint import STATISTICS_FILE, check_checkpoint_dir, load_checkpoint, save_checkpoint

_log = logging.getLogger(__name__)

MERGE_DTYPES = {"bf16": torch.bfloat16, "fp32": torch.float32}
ADAPTER_CONFIG = "adapter_config.json"
ADAPTER_WEIGHTS = ("adapter_model.safetensors", "adapter_model.bin")
RUN_CONFIG = "run_config.json"  # prismatic.training.runs.RUN_CONFIG (imported lazily with export_run)


def merge_lora(source: Path, out_dir: Path, dtype: str = "bf16", base: Path | None = None,
               overwrite: bool = False) -> Path:
    """Write ``source`` (a run directory or a peft adapter folder) with its LoRA merged to ``out_dir`` in the
    released layout, in ``dtype`` (``bf16`` or ``fp32``); returns ``out_dir``.

    The base is loaded once, in ``dtype``, and merged in place: one copy of the model in memory.
    """
    source, out_dir = Path(source), Path(out_dir)
    if dtype not in MERGE_DTYPES:
        raise ValueError(f"unknown merge dtype {dtype!r}; choose one of {sorted(MERGE_DTYPES)}")
    if not source.is_dir():
        raise FileNotFoundError(f"{source} does not exist or is not a directory; pass a training run directory "
                                f"(with {RUN_CONFIG}) or a peft adapter folder (with {ADAPTER_CONFIG})")
    if out_dir.exists() and not overwrite:
        raise FileExistsError(f"{out_dir} exists; pass --overwrite (overwrite=True) to replace it, or choose "
                              f"another output directory")
    _refuse_to_replace(out_dir, source)
    if (source / RUN_CONFIG).is_file():
        if base is not None:
            raise ValueError(f"{source} is a training run directory: its base is the run's pretrained_checkpoint "
                             f"(from {RUN_CONFIG}); drop --base")
        from prismatic.training.runs import export_run

        return export_run(source, out_dir, checkpoint=None, overwrite=overwrite, dtype=dtype)
    if (source / ADAPTER_CONFIG).is_file():
        return _merge_adapter(source, out_dir, MERGE_DTYPES[dtype], base, overwrite)
    hint = ""
    if (source / "config.json").is_file():
        hint = " (it looks like a full model checkpoint: there is no adapter in it to merge)"
    elif (source / "checkpoints").is_dir():
        hint = f" (it has checkpoints/ but no {RUN_CONFIG}: was it made by vla_scripts/train.py?)"
    raise FileNotFoundError(
        f"{source} is neither a training run directory ({RUN_CONFIG} + checkpoints/step-*/) nor a peft adapter "
        f"folder ({ADAPTER_CONFIG} + adapter_model.safetensors){hint}; pass one of those"
    )


def _merge_adapter(adapter_dir: Path, out_dir: Path, dtype: torch.dtype, base: Path | None,
                   overwrite: bool) -> Path:
    from peft import PeftModel

    adapter_cfg = json.loads((adapter_dir / ADAPTER_CONFIG).read_text())
    if not any((adapter_dir / f).is_file() for f in ADAPTER_WEIGHTS):
        raise FileNotFoundError(f"{adapter_dir} has {ADAPTER_CONFIG} but no adapter weights ({ADAPTER_WEIGHTS[0]}); "
                                f"was the adapter saved completely?")
    if adapter_cfg.get("peft_type", "LORA") != "LORA":
        raise ValueError(f"{adapter_dir} holds a {adapter_cfg['peft_type']} adapter; only LoRA adapters can be merged")
    base = _find_base(adapter_dir, adapter_cfg, base)
    _refuse_to_replace(out_dir, base)
    model, processor = load_checkpoint(base, dtype=dtype)
    try:
        peft_model = PeftModel.from_pretrained(model, adapter_dir)
    except ValueError as err:
        if "not found in the base model" not in str(err):
            raise
        raise ValueError(f"the adapter in {adapter_dir} does not fit the base {base}: its target_modules "
                         f"{adapter_cfg.get('target_modules')} are not modules of that model ({err}); pass the "
                         f"--base the adapter was trained on") from err
    except RuntimeError as err:  # size mismatch while loading the adapter weights
        raise ValueError(f"the adapter in {adapter_dir} does not fit the base {base} ({err}); pass the --base the "
                         f"adapter was trained on") from err
    _check_every_adapter_weight_loaded(peft_model, adapter_dir, base)
    model = peft_model.merge_and_unload()
    model = model.to(dtype)
    model.config.dtype = dtype
    stats_file = adapter_dir / STATISTICS_FILE
    if stats_file.is_file():
        model.norm_stats = json.loads(stats_file.read_text())
        model.config.norm_stats = model.norm_stats
    else:
        _log.warning("%s has no %s: the merged model keeps the base's statistics (%s); if the adapter was "
                     "fine-tuned on other data, copy that run's %s into %s and merge again", adapter_dir,
                     STATISTICS_FILE, sorted(model.norm_stats), STATISTICS_FILE, adapter_dir)
    return save_checkpoint(model.eval(), processor, out_dir, overwrite=overwrite)


def _find_base(adapter_dir: Path, adapter_cfg: dict, base: Path | None) -> Path:
    named = adapter_cfg.get("base_model_name_or_path")
    if base is None:
        if not named:
            raise FileNotFoundError(f"{adapter_dir}/{ADAPTER_CONFIG} names no base_model_name_or_path; pass --base "
                                    f"BASE_DIR (the released-layout OpenVLA directory the adapter was trained on)")
        base = Path(named).expanduser()
        if not base.is_dir():
            raise FileNotFoundError(
                f"the adapter's base {named!r} (base_model_name_or_path in {adapter_dir}/{ADAPTER_CONFIG}) is not a "
                f"local directory; download it (e.g. `huggingface-cli download {named} --local-dir DIR`) and pass "
                f"--base DIR")
    try:
        return check_checkpoint_dir(base)
    except FileNotFoundError as err:
        raise FileNotFoundError(f"cannot find the adapter's base: {err}; pass --base with the released-layout "
                                f"OpenVLA directory the adapter was trained on") from err


def _check_every_adapter_weight_loaded(peft_model, adapter_dir: Path, base: Path) -> None:
    """peft matches ``target_modules`` by name suffix and only fails when *none* matches; an adapter trained on a
    differently named model can then load partly, and the rest of its weights is dropped without an error."""
    from peft.utils import get_peft_model_state_dict, load_peft_weights

    def lora_keys(names) -> set[str]:  # peft also saves targeted embedding layers / LM heads whole: not adapters
        return {n for n in names if ".lora_" in n}

    saved = lora_keys(load_peft_weights(str(adapter_dir), device="cpu"))
    expected = lora_keys(get_peft_model_state_dict(peft_model, save_embedding_layers=False))
    unused, missing = sorted(saved - expected), sorted(expected - saved)
    if unused or missing:
        detail = "; ".join(part for part in (
            f"{len(unused)} adapter weights have no module in the base (e.g. {unused[:3]})" if unused else "",
            f"{len(missing)} adapted modules have no weights in the adapter (e.g. {missing[:3]})" if missing else "",
        ) if part)
        raise ValueError(f"the adapter in {adapter_dir} does not fit the base {base}: {detail}; pass the --base the "
                         f"adapter was trained on")


def _refuse_to_replace(out_dir: Path, keep: Path) -> None:
    """Replacing ``out_dir`` must not delete the directory being read (nor one holding it)."""
    out, keep = out_dir.resolve(), keep.resolve()
    if out == keep or out in keep.parents:
        raise ValueError(f"the output directory {out_dir} would replace {keep}, which the merge reads; choose "
                         f"another output directory")
