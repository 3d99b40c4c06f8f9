"""The starting model of a run, built so that a 7B fits: real weights once, on rank 0; a ``meta`` skeleton
everywhere; shards materialized on each rank's device.

1. Rank 0 builds the starting model on the CPU: a released-layout checkpoint in its stored dtype
   (``--vla.load_dtype``; the release ships bf16) or ``vla.base_vlm`` with random or pretrained-component weights.
   Other ranks read only the config.
2. Every rank builds the same architecture on ``meta`` (no memory), applies the training stage, and sets the
   dtypes of training: trainable parameters in fp32 (AdamW's master weights), frozen ones in the load dtype when
   mixed precision is on (a LoRA run keeps its base in bf16, as the release's memory).
3. ``fully_shard`` the skeleton, allocate each rank's shards on its device (``to_empty``), recompute the buffers
   that are not in a state dict (RoPE frequencies), and scatter rank 0's weights with ``broadcast_from_rank0``.

Peak host memory: one copy of the model on rank 0 (in the load dtype), nothing on the other ranks.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn
from torch.distributed.checkpoint.state_dict import StateDictOptions, set_model_state_dict

from prismatic.conf.models import ModelConfig
from prismatic.conf.vla import VLAConfig
from prismatic.models.action_heads import HEADS_WITH_ACTION_DIM, check_head
from prismatic.models.checkpoint import STATISTICS_FILE, check_checkpoint_dir, load_checkpoint
from prismatic.models.configuration_prismatic import OpenVLAConfig
from prismatic.models.materialize import build_processor, build_tokenizer, build_vla, vla_config
from prismatic.models.modeling_prismatic import OpenVLAForActionPrediction
from prismatic.models.processing_prismatic import PrismaticProcessor
from prismatic.training.stages import LoRAConfig, apply_stage, freeze_unused_parameters

_log = logging.getLogger(__name__)

DTYPES = {"auto": None, "bf16": torch.bfloat16, "fp16": torch.float16, "fp32": torch.float32}
ATTENTION = ("sdpa", "eager", "flash_attention_2")


def parse_dtype(name: str) -> torch.dtype | None:
    if name not in DTYPES:
        raise ValueError(f"unknown dtype {name!r}; choose one of {sorted(DTYPES)}")
    return DTYPES[name]


def lora_config(vla: VLAConfig) -> LoRAConfig:
    return LoRAConfig(rank=vla.lora_rank, alpha=vla.lora_alpha, dropout=vla.lora_dropout)


def check_attention(name: str) -> str:
    """The LLM's attention kernel; flash-attention must be installed to be asked for."""
    if name not in ATTENTION:
        raise ValueError(f"unknown attn_implementation {name!r}; choose one of {ATTENTION}")
    if name == "flash_attention_2":
        import importlib.util

        if importlib.util.find_spec("flash_attn") is None:
            raise ValueError("attn_implementation='flash_attention_2' needs the flash-attn package (pip install "
                             "flash-attn, CUDA only); use --vla.attn_implementation sdpa instead")
    return name


def starting_config(vla: VLAConfig, pretrained_checkpoint: Path | None, tokenizer_path: str | None = None
                    ) -> tuple[OpenVLAConfig, PrismaticProcessor]:
    """Config and processor of the starting model (cheap: no weights)."""
    if pretrained_checkpoint is not None:
        path = check_checkpoint_dir(pretrained_checkpoint)
        config, processor = OpenVLAConfig.from_pretrained(path, **vla_fields(vla)), PrismaticProcessor.from_pretrained(path)
        processor.image_processor.num_images_in_input = config.num_images_in_input
        return config, processor
    model_cfg = ModelConfig.named(vla.base_vlm)
    tokenizer = build_tokenizer(model_cfg, tokenizer_path)
    config = vla_config(model_cfg, norm_stats={}, tokenizer=tokenizer, **vla_fields(vla))
    return config, build_processor(config, tokenizer)


def vla_fields(vla: VLAConfig) -> dict[str, Any]:
    """The experiment's action head and inputs, as model config fields (a released checkpoint gets a new head,
    a wrist view or a state input this way; the new modules start from random weights)."""
    check_head(vla.action_head)
    if vla.action_chunk < 1:
        raise ValueError(f"action_chunk must be >= 1, got {vla.action_chunk}")
    views = tuple(vla.camera_views)
    if not views or views[0] != "primary" or len(set(views)) != len(views):
        raise ValueError(f"camera_views must start with 'primary' and name distinct cameras (primary, secondary, "
                         f"wrist), got {list(views)} (e.g. --vla.camera_views '[primary, wrist]')")
    if vla.proprio_dim < 0:
        raise ValueError(f"proprio_dim must be >= 0, got {vla.proprio_dim}")
    return {"action_head": vla.action_head, "action_chunk": vla.action_chunk,
            "action_dim": vla.action_dim if vla.action_head in HEADS_WITH_ACTION_DIM else None,
            "num_images_in_input": len(views), "proprio_dim": vla.proprio_dim, "flow_steps": vla.flow_steps,
            "flow_context": vla.flow_context}


def starting_weights(vla: VLAConfig, pretrained_checkpoint: Path | None, config: OpenVLAConfig,
                     pretrained: dict[str, Any] | None = None) -> OpenVLAForActionPrediction:
    """The real starting model on the CPU (rank 0 only)."""
    if pretrained_checkpoint is not None:
        model, _ = load_checkpoint(pretrained_checkpoint, dtype=parse_dtype(vla.load_dtype) or "auto",
                                   **vla_fields(vla))
        return model
    model = build_vla(config)
    sources = {k: v for k, v in (pretrained or {}).items() if v}
    if sources:
        from prismatic.models.pretrained import initialize_pretrained

        for line in initialize_pretrained(model, **(pretrained or {})):
            _log.info("pretrained initialization: %s", line)
    else:
        _log.warning("no --pretrained_checkpoint, --vla.vision_weights, --vla.llm_weights or --vla.pretrained_vlm: "
                     "%s starts from random weights", vla.base_vlm)
    return model


def training_dtypes(model: nn.Module, frozen_dtype: torch.dtype) -> None:
    """Trainable parameters in fp32 (master weights), frozen ones in ``frozen_dtype``."""
    for p in model.parameters():
        p.data = p.data.to(torch.float32 if p.requires_grad else frozen_dtype)


def with_stage(model: nn.Module, vla: VLAConfig, frozen_dtype: torch.dtype | None) -> nn.Module:
    """The training stage (and, unless ``frozen_dtype`` is None, the training dtypes) applied to ``model``."""
    model = apply_stage(model, vla.stage, lora_config(vla))
    freeze_unused_parameters(model)
    if frozen_dtype is not None:
        training_dtypes(model, frozen_dtype)
    return model


def reset_nonpersistent_buffers(model: nn.Module, device: torch.device) -> None:
    """Recompute the buffers a state dict does not carry (after ``to_empty`` they hold garbage)."""
    from transformers.modeling_rope_utils import ROPE_INIT_FUNCTIONS

    for name, module in model.named_modules():
        own = set(module._non_persistent_buffers_set)
        if not own:
            continue
        if own == {"inv_freq", "original_inv_freq"} and hasattr(module, "rope_type"):
            init = (module.compute_default_rope_parameters if module.rope_type == "default"
                    else ROPE_INIT_FUNCTIONS[module.rope_type])
            inv_freq, module.attention_scaling = init(module.config, device=device)
            module.inv_freq = inv_freq.to(device)
            module.original_inv_freq = inv_freq.clone().to(device)
        else:
            raise NotImplementedError(f"{name} ({type(module).__name__}) has non-persistent buffers {sorted(own)} "
                                      f"that meta-device initialization does not know how to recompute")


def build_sharded_model(vla: VLAConfig, pretrained_checkpoint: Path | None, tokenizer_path: str | None,
                        shard: Any, device: torch.device, is_main: bool,
                        pretrained: dict[str, Any] | None = None) -> tuple[nn.Module, PrismaticProcessor, OpenVLAConfig]:
    """Steps 1-3 of the module docstring. ``shard(model) -> model`` wraps a skeleton with FSDP."""
    config, processor = starting_config(vla, pretrained_checkpoint, tokenizer_path)
    config.text_config._attn_implementation = check_attention(vla.attn_implementation)
    load_dtype = parse_dtype(vla.load_dtype)
    stored = getattr(config, "dtype", None) or getattr(config.text_config, "dtype", None) or torch.float32
    if isinstance(stored, str):
        stored = getattr(torch, stored)
    frozen_dtype = (load_dtype or stored) if vla.enable_mixed_precision_training else torch.float32

    full_state: dict[str, torch.Tensor] = {}
    if is_main:
        # Kept in the dtype it was loaded in: the shards receive it and cast it themselves, so rank 0 never holds
        # an fp32 copy of a bf16 checkpoint.
        real = with_stage(starting_weights(vla, pretrained_checkpoint, config, pretrained), vla, None)
        full_state = real.state_dict()
    skeleton = with_stage(build_vla(config, device="meta"), vla, frozen_dtype)
    if pretrained_checkpoint is not None:
        stats_file = check_checkpoint_dir(pretrained_checkpoint) / STATISTICS_FILE  # a hub id resolves too
        base = skeleton.get_base_model() if hasattr(skeleton, "get_base_model") else skeleton
        if stats_file.is_file():
            import json

            base.norm_stats = json.loads(stats_file.read_text())
            base.config.norm_stats = base.norm_stats
    model = shard(skeleton)
    model.to_empty(device=device)
    reset_nonpersistent_buffers(model, device)
    set_model_state_dict(model, full_state, options=StateDictOptions(full_state_dict=True, broadcast_from_rank0=True))
    del full_state
    return model, processor, config


def build_quantized_model(vla: VLAConfig, pretrained_checkpoint: Path | None, world_size: int,
                          device: torch.device | None = None) -> tuple[nn.Module, PrismaticProcessor]:
    """QLoRA: the released checkpoint's base in 4 bit on this GPU (``device``, default the current one), LoRA
    adapters in fp32 (one GPU, no FSDP: the caller must not shard it)."""
    if device is None:
        device = torch.device("cuda", torch.cuda.current_device()) if torch.cuda.is_available() else torch.device("cpu")
    if device.type != "cuda":
        raise ValueError("--vla.quantize_4bit (QLoRA) needs a CUDA GPU: bitsandbytes' 4-bit training kernels are "
                         "CUDA only; drop the flag to train LoRA in bf16")
    if pretrained_checkpoint is None:
        raise ValueError("--vla.quantize_4bit (QLoRA) quantizes a pretrained model: pass --pretrained_checkpoint "
                         "(e.g. a local copy of openvla/openvla-7b)")
    if vla.stage != "lora":
        raise ValueError(f"--vla.quantize_4bit trains LoRA adapters on a 4-bit base; set --vla.stage lora "
                         f"(got {vla.stage!r})")
    if world_size != 1:
        raise ValueError(f"--vla.quantize_4bit runs on one GPU (got {world_size} ranks): 4-bit bases are not "
                         f"sharded with FSDP here; run one process, or train LoRA in bf16 across ranks")
    return quantized_lora_model(vla, pretrained_checkpoint, device)


def quantized_lora_model(vla: VLAConfig, pretrained_checkpoint: Path, device: torch.device
                         ) -> tuple[nn.Module, PrismaticProcessor]:
    """The checkpoint with the experiment's head, views and state input (as :func:`starting_weights` loads it), its
    linear layers in NF4 on ``device`` (bf16 compute), wrapped with LoRA adapters; the new modules (head, state
    projector) and the LM head stay unquantized, so the new ones train in full. (The CPU works too, for tests.)"""
    from peft import prepare_model_for_kbit_training
    from transformers import BitsAndBytesConfig

    from prismatic.models.checkpoint import disable_unsupported_cpu_4bit_kernels

    fields = vla_fields(vla)
    path = check_checkpoint_dir(pretrained_checkpoint)
    quant = BitsAndBytesConfig(load_in_4bit=True, bnb_4bit_compute_dtype=torch.bfloat16, bnb_4bit_quant_type="nf4",
                               llm_int8_skip_modules=_unquantized_modules(path, fields, device))
    device_map: Any = "cpu" if device.type == "cpu" else {"": device.index or 0}
    model, processor = load_checkpoint(path, dtype=torch.bfloat16, quantization_config=quant, device_map=device_map,
                                       attn_implementation=check_attention(vla.attn_implementation), **fields)
    processor.image_processor.num_images_in_input = model.config.num_images_in_input
    if device.type == "cpu":
        disable_unsupported_cpu_4bit_kernels(model)
    model = prepare_model_for_kbit_training(model, use_gradient_checkpointing=vla.enable_gradient_checkpointing)
    model = apply_stage(model, "lora", lora_config(vla))
    freeze_unused_parameters(model)
    return model, processor


def _unquantized_modules(path: Path, fields: dict[str, Any], device: torch.device) -> list[str]:
    """The LM head, the new modules and (on the CPU, whose 4-bit kernels refuse them) linears of odd width."""
    from prismatic.training.stages import NEW_MODULES

    with torch.device("meta"):
        skeleton = OpenVLAForActionPrediction(OpenVLAConfig.from_pretrained(path, **fields))
    head = skeleton.get_output_embeddings()
    names = [n for n, m in skeleton.named_modules() if m is head] + list(NEW_MODULES)
    if device.type == "cpu":
        names += [n for n, m in skeleton.named_modules() if isinstance(m, nn.Linear) and m.in_features % 2]
    return names
