"""Pretrained initialization for pretraining (issue 10): load timm DINOv2 / SigLIP towers, an HF Llama-2, or a
Prismatic VLM run into an already-built OpenVLA model, on the CPU, in the model's dtype.

Formats:

- vision (``--vla.vision_weights``, one per tower in the order of ``config.timm_model_ids``): a timm checkpoint file
  (``.safetensors``, or ``.bin`` / ``.pth`` read with ``weights_only=True``) or a timm hub folder holding one of
  :data:`TIMM_FILES`. Keys are timm's; timm's own ``checkpoint_filter_fn`` converts foreign layouts (open_clip's
  ``visual.trunk.*``, original DINOv2) and resamples ``pos_embed`` (DINOv2 ships at 518 px), LayerScale ``gamma``
  becomes ``scale_factor`` (SPEC §1) and a classifier ``head`` is dropped (we build with ``num_classes=0``).
- LLM (``--vla.llm_weights``): an HF Llama directory (``config.json`` + ``model.safetensors`` / sharded safetensors +
  index / ``pytorch_model*.bin``), copied tensor by tensor; its vocab rows fill the first rows of our padded
  embedding and LM head, the ``<PAD>`` / padding rows keep their initialization.
- Prismatic VLM (``--pretrained_vlm``): a prismatic-vlms run directory, ``config.json`` (``{"model": {...}}``) and
  ``checkpoints/latest-checkpoint.pt`` = ``{"model": {"projector": ..., "llm_backbone": ..., ["vision_backbone"]}}``
  with ``llm.``-prefixed LLM keys, ``nn.Sequential`` projector keys (``projector.0`` / ``.2`` / ``.4``) and vision
  keys under ``featurizer`` (single), ``dino_featurizer`` / ``siglip_featurizer`` (fused, prismatic-vlms' names) or
  ``featurizer`` / ``fused_featurizer`` (OpenVLA's names), with timm's ``gamma``.
"""

from __future__ import annotations

import json
import re
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn
from timm.models import load_state_dict as timm_load_state_dict
from transformers import LlamaConfig
from transformers.modeling_utils import load_state_dict as hf_load_state_dict
from transformers.utils import SAFE_WEIGHTS_INDEX_NAME, SAFE_WEIGHTS_NAME, WEIGHTS_INDEX_NAME, WEIGHTS_NAME
from transformers.utils.hub import get_checkpoint_shard_files

#: the trainer flags named in error messages
VISION_FLAG, LLM_FLAG, VLM_FLAG = "--vla.vision_weights", "--vla.llm_weights", "--pretrained_vlm"
CHECKPOINT_FLAG = "--pretrained_checkpoint"
#: weight files looked for, in this order, in a timm hub folder
TIMM_FILES = ("model.safetensors", "pytorch_model.bin", "open_clip_model.safetensors", "open_clip_pytorch_model.bin")
TIMM_SUFFIXES = (".safetensors", ".bin", ".pth", ".pt")
VLM_CHECKPOINT = Path("checkpoints") / "latest-checkpoint.pt"
#: prismatic-vlms ``vision_backbone`` prefixes of tower 0 and tower 1
VLM_TOWER_PREFIXES = (("featurizer.", "dino_featurizer."), ("fused_featurizer.", "siglip_featurizer."))
TOWER_NAMES = ("featurizer", "fused_featurizer")
#: buffers older HF Llama checkpoints carry that are recomputed (non-persistent) today
IGNORED_LLM_KEYS = re.compile(r".*rotary_emb\.inv_freq$")
LLM_SHAPE_FIELDS = ("hidden_size", "num_hidden_layers", "num_attention_heads", "num_key_value_heads",
                    "intermediate_size")

EXPECTS = {
    VISION_FLAG: "timm checkpoints, one per vision tower (a .safetensors/.bin/.pth file or a timm hub folder)",
    LLM_FLAG: "an HF Llama directory (config.json with model_type 'llama' + model*.safetensors or pytorch_model*.bin)",
    VLM_FLAG: f"a Prismatic VLM run directory (config.json with a 'model' dict + {VLM_CHECKPOINT})",
}


# === What kind of folder is this? (for errors that say which flag a path belongs to) ===
def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _folder_kind(path: Path) -> tuple[str, str] | None:
    """``(flag, description)`` of the flag a folder belongs to, or None when it is not recognizable."""
    cfg = _read_json(path / "config.json") or {}
    if (path / VLM_CHECKPOINT).is_file() or isinstance(cfg.get("model"), dict):
        return VLM_FLAG, "a Prismatic VLM run directory"
    model_type = cfg.get("model_type")
    if model_type in ("openvla", "prismatic"):
        return CHECKPOINT_FLAG, f"an HF {model_type} checkpoint (released OpenVLA layout)"
    if model_type == "llama":
        return LLM_FLAG, "an HF Llama directory"
    if model_type is not None:
        return "", f"an HF {model_type!r} model directory (not supported)"
    if "architecture" in cfg or any((path / f).is_file() for f in TIMM_FILES):
        return VISION_FLAG, "a timm checkpoint folder"
    return None


def _reject_wrong_kind(path: Path, flag: str) -> None:
    kind = _folder_kind(path)
    if kind is not None and kind[0] != flag:
        where = f"; pass it as {kind[0]}" if kind[0] else ""
        raise ValueError(f"{flag} expects {EXPECTS[flag]}, but {path} is {kind[1]}{where}")


def _check_materialized(model: nn.Module) -> None:
    if any(t.is_meta for t in model.state_dict().values()):
        raise ValueError("pretrained weights load into a model built on the CPU (or a GPU), not on 'meta'")


# === Strict copy into a module ===
def _examples(keys: Sequence[str], n: int = 4) -> str:
    shown = ", ".join(sorted(keys, key=lambda k: (k.count("."), k))[:n])  # top-level names first: most telling
    return f"{shown}, ... ({len(keys)} in all)" if len(keys) > n else shown


def _mismatch(where: str, missing: list[str], unexpected: list[str], shapes: list[str], fix: str) -> ValueError:
    parts = []
    if missing:
        parts.append(f"missing {_examples(missing)}")
    if unexpected:
        parts.append(f"unexpected {_examples(unexpected)}")
    if shapes:
        parts.append(f"shape mismatch {_examples(shapes, 3)}")
    return ValueError(f"{where} does not match the model: {'; '.join(parts)}. Fix: {fix}")


def _check_and_copy(module: nn.Module, state: Mapping[str, torch.Tensor], where: str, fix: str) -> int:
    """Copy ``state`` into ``module`` (every key, same shapes, cast to the module's dtype); raise on any mismatch."""
    targets = module.state_dict(keep_vars=True)
    missing = sorted(set(targets) - set(state))
    unexpected = sorted(set(state) - set(targets))
    shapes = [f"{k} {tuple(state[k].shape)} vs ours {tuple(targets[k].shape)}"
              for k in sorted(set(targets) & set(state)) if state[k].shape != targets[k].shape]
    if missing or unexpected or shapes:
        raise _mismatch(where, missing, unexpected, shapes, fix)
    with torch.no_grad():
        for key, target in targets.items():
            target.copy_(state[key])
    return len(targets)


# === Vision towers (timm) ===
def _towers(model: nn.Module) -> list[nn.Module]:
    backbone = model.vision_backbone
    return [backbone.featurizer] + ([backbone.fused_featurizer] if backbone.use_fused_vision_backbone else [])


def _resolve_timm_file(source: Path, where: str, timm_id: str) -> Path:
    if not source.exists():
        raise FileNotFoundError(f"{where}: {source} does not exist ({VISION_FLAG} expects {EXPECTS[VISION_FLAG]})")
    if source.is_dir():
        _reject_wrong_kind(source, VISION_FLAG)
        arch = (_read_json(source / "config.json") or {}).get("architecture")
        if arch is not None and arch != timm_id.split(".")[0]:
            raise ValueError(f"{where}: {source} holds timm architecture {arch!r}, the tower is {timm_id!r}; "
                             f"give {VISION_FLAG} in the order of config.timm_model_ids")
        for name in TIMM_FILES:
            if (source / name).is_file():
                return source / name
        raise FileNotFoundError(f"{where}: {source} holds none of {list(TIMM_FILES)} ({VISION_FLAG} expects "
                                f"{EXPECTS[VISION_FLAG]})")
    if source.suffix not in TIMM_SUFFIXES:
        raise ValueError(f"{where}: {source} is not a timm checkpoint ({'/'.join(TIMM_SUFFIXES)}); "
                         f"{VISION_FLAG} expects {EXPECTS[VISION_FLAG]}")
    return source


def _tower_state(vit: nn.Module, state: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], list[str]]:
    """timm keys -> ours: the model module's ``checkpoint_filter_fn`` (layouts, ``pos_embed`` resampling), LayerScale
    ``gamma`` -> ``scale_factor``, an unused classifier ``head`` dropped. Returns the state and notes for the log."""
    notes = []
    old_pos = state.get("pos_embed")
    filter_fn = getattr(sys.modules[type(vit).__module__], "checkpoint_filter_fn", None)
    if filter_fn is not None:
        state = filter_fn(state, vit)
    new_pos = state.get("pos_embed")
    if old_pos is not None and new_pos is not None and old_pos.shape != new_pos.shape:
        notes.append(f"pos_embed resampled {tuple(old_pos.shape)} -> {tuple(new_pos.shape)}")
    ours = vit.state_dict(keep_vars=True)
    out = {}
    for key, value in state.items():
        if key.endswith(".gamma") and key.removesuffix(".gamma") + ".scale_factor" in ours:
            key = key.removesuffix(".gamma") + ".scale_factor"
        out[key] = value
    dropped = sorted(k for k in out if k.startswith("head.") and k not in ours)
    for key in dropped:
        del out[key]
    if dropped:
        notes.append(f"classifier {'/'.join(dropped)} dropped")
    return out, notes


def _check_vision_count(model: nn.Module, sources: Sequence[str | Path]) -> None:
    timm_ids = list(model.config.timm_model_ids)
    if len(sources) != len(timm_ids):
        raise ValueError(f"{VISION_FLAG} got {len(sources)} path(s) for {len(timm_ids)} vision tower(s) "
                         f"{timm_ids}: give one timm checkpoint per tower, in that order")


def load_vision_weights(model: nn.Module, sources: Sequence[str | Path]) -> list[str]:
    """Load one timm checkpoint per vision tower (order of ``config.timm_model_ids``); returns log lines."""
    _check_materialized(model)
    towers, timm_ids = _towers(model), list(model.config.timm_model_ids)
    _check_vision_count(model, sources)
    lines = []
    for i, (vit, source, timm_id) in enumerate(zip(towers, sources, timm_ids)):
        where = f"vision tower {i + 1} ({TOWER_NAMES[i]}, {timm_id})"
        file = _resolve_timm_file(Path(source), where, timm_id)
        state, notes = _tower_state(vit, timm_load_state_dict(str(file), weights_only=True))
        fix = (f"give {VISION_FLAG} a checkpoint of {timm_id} (same timm id and model size as the model) as entry "
               f"{i + 1}; the order is config.timm_model_ids = {timm_ids}")
        n = _check_and_copy(vit, state, f"{where}: {file}", fix)
        lines.append(f"{where}: {n} tensors from {file}" + (f" ({'; '.join(notes)})" if notes else ""))
    return lines


# === LLM (HF Llama) ===
class _Tensors:
    """Tensors of one weights file, read one at a time (safetensors) or memory-mapped (torch .bin)."""

    def __init__(self, file: Path | None = None, state: Mapping[str, torch.Tensor] | None = None) -> None:
        self.file, self._state, self._safe = file, state, None
        if state is None and str(file).endswith(".safetensors"):
            from safetensors import safe_open

            self._safe = safe_open(str(file), framework="pt", device="cpu")
        elif state is None:
            self._state = hf_load_state_dict(file, weights_only=True)  # mmap: no copy in memory

    def keys(self) -> list[str]:
        return list(self._safe.keys()) if self._safe is not None else list(self._state)

    def shape(self, key: str) -> tuple[int, ...]:
        return tuple(self._safe.get_slice(key).get_shape()) if self._safe is not None else tuple(self._state[key].shape)

    def tensor(self, key: str) -> torch.Tensor:
        return self._safe.get_tensor(key) if self._safe is not None else self._state[key]


def _llm_weight_files(llm_dir: Path) -> list[Path]:
    for index_name, single in ((SAFE_WEIGHTS_INDEX_NAME, SAFE_WEIGHTS_NAME), (WEIGHTS_INDEX_NAME, WEIGHTS_NAME)):
        if (llm_dir / index_name).is_file():
            files, _ = get_checkpoint_shard_files(str(llm_dir), str(llm_dir / index_name))
            absent = [f for f in files if not Path(f).is_file()]
            if absent:
                raise FileNotFoundError(f"{llm_dir / index_name} lists shards that are absent: {absent[:3]}")
            return [Path(f) for f in files]
        if (llm_dir / single).is_file():
            return [llm_dir / single]
    raise FileNotFoundError(f"{llm_dir} holds no {SAFE_WEIGHTS_NAME}, {SAFE_WEIGHTS_INDEX_NAME}, {WEIGHTS_NAME} or "
                            f"{WEIGHTS_INDEX_NAME} ({LLM_FLAG} expects {EXPECTS[LLM_FLAG]})")


def _base_vocab(model: nn.Module) -> int:
    return model.config.text_config.vocab_size - model.config.pad_to_multiple_of


def _copy_llm(
    lm: nn.Module, shards: Iterable[_Tensors], base_vocab: int, where: str, fix: str
) -> tuple[int, list[str]]:
    """Strict, tensor-by-tensor copy into the HF causal LM ``lm``. Embedding / LM-head rows may number
    ``base_vocab`` (a base Llama: copied into the first rows) or ours (an already-resized model)."""
    shards = list(shards)
    targets = lm.state_dict(keep_vars=True)
    row_keys = {n for n, p in lm.named_parameters()
                if p is lm.get_input_embeddings().weight or p is lm.get_output_embeddings().weight}
    shapes = {k: (s, sh.shape(k)) for s, sh in enumerate(shards) for k in sh.keys() if not IGNORED_LLM_KEYS.match(k)}
    missing, unexpected = sorted(set(targets) - set(shapes)), sorted(set(shapes) - set(targets))
    bad = []
    for key in sorted(set(targets) & set(shapes)):
        theirs, ours = shapes[key][1], tuple(targets[key].shape)
        if theirs != ours and not (key in row_keys and theirs == (base_vocab, *ours[1:])):
            bad.append(f"{key} {theirs} vs ours {ours}")
    if missing or unexpected or bad:
        raise _mismatch(where, missing, unexpected, bad, fix)
    partial = sorted(k for k in row_keys if shapes[k][1][0] != targets[k].shape[0])
    with torch.no_grad():
        for s, shard in enumerate(shards):
            for key in shard.keys():
                if key in targets and shapes[key][0] == s:
                    value, target = shard.tensor(key), targets[key]
                    (target if value.shape == target.shape else target[: value.shape[0]]).copy_(value)
    notes = [f"{'/'.join(partial)}: first {base_vocab} of {targets[partial[0]].shape[0]} rows"] if partial else []
    return len(targets), notes


def _check_llm_config(llm_dir: Path, model: nn.Module) -> None:
    _reject_wrong_kind(llm_dir, LLM_FLAG)
    cfg = _read_json(llm_dir / "config.json")
    if cfg is None:
        raise FileNotFoundError(f"{llm_dir} has no readable config.json ({LLM_FLAG} expects {EXPECTS[LLM_FLAG]})")
    if cfg.get("model_type") != "llama":
        raise ValueError(f"{llm_dir}/config.json has model_type {cfg.get('model_type')!r}; {LLM_FLAG} expects "
                         f"{EXPECTS[LLM_FLAG]}")
    theirs, ours = LlamaConfig.from_pretrained(llm_dir), model.language_model.config
    diffs = [f"{f} {getattr(theirs, f)} (dir) vs {getattr(ours, f)} (model)"
             for f in LLM_SHAPE_FIELDS if getattr(theirs, f) != getattr(ours, f)]
    if theirs.vocab_size != _base_vocab(model):
        diffs.append(f"vocab_size {theirs.vocab_size} (dir) vs base vocab {_base_vocab(model)} (model, before <PAD>)")
    if diffs:
        raise ValueError(f"{llm_dir} is not the model's LLM ({model.config.llm_backbone_id}): {'; '.join(diffs)}. "
                         f"Fix: give {LLM_FLAG} the HF directory of {model.config.hf_llm_id or 'that LLM'}, or pick "
                         f"the base VLM whose LLM this is")


def load_llm_weights(model: nn.Module, llm_dir: str | Path) -> list[str]:
    """Load a local HF Llama directory into ``model.language_model``, shard by shard; returns log lines."""
    _check_materialized(model)
    llm_dir = Path(llm_dir)
    if not llm_dir.exists():
        raise FileNotFoundError(f"{LLM_FLAG}: {llm_dir} does not exist ({LLM_FLAG} expects {EXPECTS[LLM_FLAG]})")
    if not llm_dir.is_dir():
        hint = f"; a single weights file such as a timm checkpoint belongs in {VISION_FLAG}" \
            if llm_dir.suffix in TIMM_SUFFIXES else ""
        raise ValueError(f"{LLM_FLAG} expects {EXPECTS[LLM_FLAG]}, but {llm_dir} is a file{hint}")
    _check_llm_config(llm_dir, model)
    files = _llm_weight_files(llm_dir)
    n, notes = _copy_llm(model.language_model, (_Tensors(f) for f in files), _base_vocab(model),
                         f"{LLM_FLAG} {llm_dir}", f"give {LLM_FLAG} an unmodified HF Llama directory")
    return [f"language model: {n} tensors from {llm_dir} ({len(files)} file(s){''.join(f'; {x}' for x in notes)})"]


# === Prismatic VLM (prismatic-vlms run directory) ===
def _open_prismatic_vlm(vlm_dir: Path) -> tuple[dict[str, Any], dict[str, Mapping[str, torch.Tensor]], Path]:
    """``(config["model"], checkpoint["model"], checkpoint path)``; tensors memory-mapped."""
    if not vlm_dir.exists():
        raise FileNotFoundError(f"{VLM_FLAG}: {vlm_dir} does not exist ({VLM_FLAG} expects {EXPECTS[VLM_FLAG]})")
    if not vlm_dir.is_dir():
        hint = f"; pass its run directory {vlm_dir.parent.parent}" if vlm_dir.name.endswith(".pt") else ""
        raise ValueError(f"{VLM_FLAG} expects {EXPECTS[VLM_FLAG]}, but {vlm_dir} is a file{hint}")
    _reject_wrong_kind(vlm_dir, VLM_FLAG)
    cfg = (_read_json(vlm_dir / "config.json") or {}).get("model")
    ckpt = vlm_dir / VLM_CHECKPOINT
    if not isinstance(cfg, dict) or not ckpt.is_file():
        absent = [n for n, ok in (("config.json with a 'model' dict", isinstance(cfg, dict)),
                                  (str(VLM_CHECKPOINT), ckpt.is_file())) if not ok]
        raise FileNotFoundError(f"{vlm_dir} is not a Prismatic VLM run directory: missing {absent} "
                                f"({VLM_FLAG} expects {EXPECTS[VLM_FLAG]})")
    absent = [f for f in ("vision_backbone_id", "llm_backbone_id", "arch_specifier") if f not in cfg]
    if absent:
        raise ValueError(f"{vlm_dir}/config.json: the 'model' dict lacks {absent}")
    try:
        payload = torch.load(ckpt, map_location="cpu", weights_only=True, mmap=True)
    except RuntimeError:  # a legacy (non-zip) torch.save file cannot be memory-mapped
        payload = torch.load(ckpt, map_location="cpu", weights_only=True)
    groups = payload.get("model") if isinstance(payload, dict) else None
    if not isinstance(groups, dict) or not {"projector", "llm_backbone"} <= set(groups):
        found = sorted(groups) if isinstance(groups, dict) else type(payload).__name__
        raise ValueError(f"{ckpt} holds {found}, not {{'model': {{'projector', 'llm_backbone', ...}}}} (an align-stage "
                         f"checkpoint holds only the projector: use the finetune-stage run)")
    return cfg, groups, ckpt


def _check_vlm_matches(model: nn.Module, cfg: Mapping[str, Any], vlm_dir: Path) -> None:
    ours = model.config
    pairs = {"vision_backbone_id": (cfg["vision_backbone_id"], ours.vision_backbone_id),
             "llm_backbone_id": (cfg["llm_backbone_id"], ours.llm_backbone_id),
             "projector": (cfg["arch_specifier"].split("+")[-1], ours.arch_specifier.split("+")[-1])}
    diffs = [f"{name} {theirs!r} (VLM) vs {mine!r} (model)" for name, (theirs, mine) in pairs.items() if theirs != mine]
    if diffs:
        raise ValueError(
            f"{vlm_dir} is the Prismatic VLM {cfg.get('model_id')!r} ({cfg['vision_backbone_id']}, "
            f"{cfg['llm_backbone_id']}, {cfg['arch_specifier']}), the model is built as ({ours.vision_backbone_id}, "
            f"{ours.llm_backbone_id}, {ours.arch_specifier}): {'; '.join(diffs)}. Fix: pick the base VLM config "
            f"(base_vlm) with these backbones, or another {VLM_FLAG}")


def _projector_state(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """prismatic-vlms ``projector.<i>.*`` (an ``nn.Sequential``; ``projector.*`` for ``linear``) -> ``fc<n>.*``."""
    out, layers = {}, {}
    for key, value in state.items():
        if m := re.fullmatch(r"projector\.(\d+)\.(weight|bias)", key):
            layers.setdefault(int(m[1]), {})[m[2]] = value
        elif m := re.fullmatch(r"projector\.(weight|bias)", key):
            out[f"fc1.{m[1]}"] = value
        else:
            out[key] = value  # already ours, or unexpected (reported by the strict copy)
    for n, index in enumerate(sorted(layers), start=1):
        out.update({f"fc{n}.{name}": value for name, value in layers[index].items()})
    return out


def _split_towers(state: Mapping[str, torch.Tensor], n_towers: int, where: str) -> list[dict[str, torch.Tensor]]:
    towers: list[dict[str, torch.Tensor]] = [{} for _ in range(n_towers)]
    stray = []
    for key, value in state.items():
        for i in range(n_towers):
            prefix = next((p for p in VLM_TOWER_PREFIXES[i] if key.startswith(p)), None)
            if prefix is not None:
                towers[i][key.removeprefix(prefix)] = value
                break
        else:
            stray.append(key)
    if stray:
        names = [p for i in range(n_towers) for p in VLM_TOWER_PREFIXES[i]]
        raise ValueError(f"{where}: vision_backbone keys outside {names}: {_examples(sorted(stray))}")
    return towers


def _apply_prismatic_vlm(model: nn.Module, cfg: Mapping[str, Any], groups: Mapping[str, Mapping[str, torch.Tensor]],
                         ckpt: Path) -> list[str]:
    fix = f"give {VLM_FLAG} an unmodified prismatic-vlms run of {cfg.get('model_id')!r}"
    n = _check_and_copy(model.projector, _projector_state(groups["projector"]), f"{ckpt} projector", fix)
    lines = [f"projector ({cfg['arch_specifier']}): {n} tensors from {ckpt}"]
    llm = groups["llm_backbone"]
    stray = sorted(k for k in llm if not k.startswith("llm."))
    if stray:
        raise ValueError(f"{ckpt}: llm_backbone keys without the 'llm.' prefix: {_examples(stray)}. Fix: {fix}")
    n, notes = _copy_llm(model.language_model, [_Tensors(state={k.removeprefix("llm."): v for k, v in llm.items()})],
                         _base_vocab(model), f"{ckpt} llm_backbone", fix)
    lines.append(f"language model ({cfg['llm_backbone_id']}): {n} tensors from {ckpt}"
                 + "".join(f" ({x})" for x in notes))
    if "vision_backbone" in groups:
        towers = _towers(model)
        for i, (vit, state) in enumerate(zip(towers, _split_towers(groups["vision_backbone"], len(towers), str(ckpt)))):
            state, notes = _tower_state(vit, state)
            where = f"vision tower {i + 1} ({TOWER_NAMES[i]}, {model.config.timm_model_ids[i]})"
            n = _check_and_copy(vit, state, f"{ckpt} {where}", fix)
            lines.append(f"{where}: {n} tensors from {ckpt}" + (f" ({'; '.join(notes)})" if notes else ""))
    for key, (theirs, mine) in {k: (cfg.get(k), getattr(model.config, k)) for k in
                                ("image_resize_strategy", "llm_max_length")}.items():
        if theirs is not None and theirs != mine:
            lines.append(f"note: the VLM was trained with {key}={theirs!r}, the model uses {mine!r}")
    return lines


def load_prismatic_vlm(model: nn.Module, vlm_dir: str | Path) -> list[str]:
    """Load a prismatic-vlms run (projector, LLM and, when saved, the vision backbone); returns log lines."""
    _check_materialized(model)
    cfg, groups, ckpt = _open_prismatic_vlm(Path(vlm_dir))
    _check_vlm_matches(model, cfg, Path(vlm_dir))
    return _apply_prismatic_vlm(model, cfg, groups, ckpt)


# === Entry point for the trainer ===
def initialize_pretrained(
    model: nn.Module,
    vision_weights: Sequence[Path] | None = None,
    llm_weights: Path | None = None,
    pretrained_vlm: Path | None = None,
) -> list[str]:
    """Load whatever pretrained parts are given into a built model; returns what was loaded (log lines).

    ``pretrained_vlm`` excludes ``llm_weights``, and takes ``vision_weights`` only when its checkpoint holds no
    vision backbone (prismatic-vlms saves the vision backbone only when it was trained). An empty list is no list.
    """
    if pretrained_vlm is not None and llm_weights is not None:
        raise ValueError(f"{VLM_FLAG} already holds the LLM: pass {VLM_FLAG} or {LLM_FLAG}, not both")
    _check_materialized(model)
    vision_weights = list(vision_weights) if vision_weights else None
    if vision_weights is not None:
        _check_vision_count(model, vision_weights)  # before anything is loaded
    lines: list[str] = []
    loaded = set()
    if pretrained_vlm is not None:
        cfg, groups, ckpt = _open_prismatic_vlm(Path(pretrained_vlm))
        _check_vlm_matches(model, cfg, Path(pretrained_vlm))
        if vision_weights is not None and "vision_backbone" in groups:
            raise ValueError(f"{ckpt} holds a vision backbone: pass {VLM_FLAG} alone, or drop {VISION_FLAG}")
        lines += _apply_prismatic_vlm(model, cfg, groups, ckpt)
        loaded |= {"projector", "language model"} | ({"vision backbone"} if "vision_backbone" in groups else set())
    if llm_weights is not None:
        lines += load_llm_weights(model, llm_weights)
        loaded.add("language model")
    if vision_weights is not None:
        lines += load_vision_weights(model, vision_weights)
        loaded.add("vision backbone")
    random = [part for part in ("vision backbone", "projector", "language model") if part not in loaded]
    if random:
        lines.append(f"random init (no pretrained weights given): {', '.join(random)}")
    return lines
