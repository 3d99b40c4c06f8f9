"""Build HF configs, models, processors and tokenizers from a named :class:`~prismatic.conf.models.ModelConfig`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from prismatic.conf.models import ModelConfig
from prismatic.models.configuration_prismatic import OpenVLAConfig
from prismatic.models.modeling_prismatic import OpenVLAForActionPrediction
from prismatic.models.processing_prismatic import PrismaticImageProcessor, PrismaticProcessor
from prismatic.models.backbones.llm.llama2 import get_llm_spec, llm_text_config, load_tokenizer, padded_vocab_size

LLAMA_SPACE_TOKEN_ID = 29871


def vla_config(
    model_cfg: ModelConfig, norm_stats: dict[str, Any] | None = None, tokenizer: Any = None, pad_to_multiple_of: int = 64,
    action_head: str = "tokens", action_chunk: int = 1, action_dim: int | None = None, num_images_in_input: int = 1,
    proprio_dim: int = 0, flow_steps: int = 10, flow_context: str = "slots",
) -> OpenVLAConfig:
    """The ``OpenVLAConfig`` of a named model with an action head (``prismatic.models.action_heads``). Vocabulary
    sizes come from ``tokenizer`` when given, else from the LLM spec (so a 7B model can be built on ``meta`` without
    downloading a tokenizer)."""
    spec = get_llm_spec(model_cfg.llm_backbone_id)
    if tokenizer is not None:
        base_vocab, pad_id = tokenizer.vocab_size, tokenizer.pad_token_id
        space_id = tokenizer.convert_tokens_to_ids("▁")
    else:
        base_vocab, pad_id, space_id = spec.base_vocab_size, spec.base_vocab_size, LLAMA_SPACE_TOKEN_ID
    if base_vocab % pad_to_multiple_of:
        # OpenVLA finds the action range as (padded vocab - pad_to_multiple_of); that only holds for such vocabs.
        raise ValueError(f"base vocab size {base_vocab} must be a multiple of pad_to_multiple_of={pad_to_multiple_of}")
    vocab = padded_vocab_size(base_vocab + 1, pad_to_multiple_of)
    return OpenVLAConfig(
        vision_backbone_id=model_cfg.vision_backbone_id,
        llm_backbone_id=model_cfg.llm_backbone_id,
        arch_specifier=model_cfg.arch_specifier,
        image_resize_strategy=model_cfg.image_resize_strategy,
        llm_max_length=model_cfg.llm_max_length,
        text_config=llm_text_config(model_cfg.llm_backbone_id, vocab, pad_id).to_dict(),
        pad_token_id=pad_id,
        pad_to_multiple_of=pad_to_multiple_of,
        hf_llm_id=spec.hf_llm_id,
        norm_stats=norm_stats,
        space_token_id=space_id,
        action_head=action_head,
        action_chunk=action_chunk,
        action_dim=action_dim,
        num_images_in_input=num_images_in_input,
        proprio_dim=proprio_dim,
        flow_steps=flow_steps,
        flow_context=flow_context,
    )


def build_vla(config: OpenVLAConfig, device: str | torch.device = "cpu") -> OpenVLAForActionPrediction:
    """A randomly initialized model; on ``meta`` no memory is allocated (shapes and counts only)."""
    with torch.device(device):
        return OpenVLAForActionPrediction(config)


def tokenizer_path_for(model_cfg: ModelConfig, override: str | Path | None = None) -> str:
    """Where to read a named model's tokenizer: ``override``, the shipped tiny one, or the HF id of the LLM."""
    if override is not None:
        return str(override)
    spec = get_llm_spec(model_cfg.llm_backbone_id)
    return spec.tokenizer_path or spec.hf_llm_id


def build_processor(config: OpenVLAConfig, tokenizer: Any) -> PrismaticProcessor:
    return PrismaticProcessor(PrismaticImageProcessor.from_model_config(config), tokenizer)


def build_tokenizer(model_cfg: ModelConfig, override: str | Path | None = None) -> Any:
    return load_tokenizer(tokenizer_path_for(model_cfg, override), model_max_length=model_cfg.llm_max_length)
