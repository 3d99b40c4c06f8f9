"""The Llama-2 LLM backbone: its configuration (written out, so nothing is downloaded to build it), tokenizer
loading with OpenVLA's ``<PAD>`` token, and the embedding size rule (pad to a multiple of 64).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from transformers import AutoTokenizer, LlamaConfig, PreTrainedTokenizerBase

TINY_TOKENIZER_DIR = Path(__file__).resolve().parents[3] / "assets" / "tiny_tokenizer"
PAD_TOKEN = "<PAD>"


@dataclass(frozen=True)
class LLMSpec:
    """A Llama-family backbone: its HF id (the tokenizer's home), prompt style and the config fields that differ
    from ``LlamaConfig``'s defaults (which *are* Llama-2 7B: hidden 4096, 32 layers, 32 heads, 11008, 2048 pos)."""

    hf_llm_id: str
    #: vocabulary size of the base tokenizer, before ``<PAD>`` (lets a model be built on ``meta`` with no tokenizer)
    base_vocab_size: int = 32000
    prompt_style: str = "pure"
    config_overrides: dict[str, Any] = field(default_factory=dict)
    #: where the tokenizer is read from when no checkpoint directory provides one
    tokenizer_path: str | None = None


LLM_BACKBONES: dict[str, LLMSpec] = {
    "llama2-7b-pure": LLMSpec("meta-llama/Llama-2-7b-hf"),
    "llama2-7b-chat": LLMSpec("meta-llama/Llama-2-7b-chat-hf"),
    "vicuna-v15-7b": LLMSpec("lmsys/vicuna-7b-v1.5", prompt_style="vicuna_v01", config_overrides={"max_position_embeddings": 4096}),
    # Tiny CPU backbone: the same LlamaForCausalLM class, a few narrow layers, the shipped 1,280-piece tokenizer.
    "tiny-llama": LLMSpec(
        "prismatic/tiny-llama",
        base_vocab_size=1280,
        config_overrides={"hidden_size": 96, "intermediate_size": 256, "num_hidden_layers": 3,
                          "num_attention_heads": 4, "num_key_value_heads": 4, "max_position_embeddings": 512},
        tokenizer_path=str(TINY_TOKENIZER_DIR),
    ),
    # Benchmark backbone: Llama-2's vocabulary and layer layout at 1/4 width and 8 layers (the inference benchmark's
    # "perf-sized" model, whose real-size vision towers dominate a CPU query as they do the 7B's).
    "perf-llama": LLMSpec(
        "meta-llama/Llama-2-7b-hf",
        config_overrides={"hidden_size": 1024, "intermediate_size": 2752, "num_hidden_layers": 8,
                          "num_attention_heads": 16, "num_key_value_heads": 16},
    ),
}


def get_llm_spec(llm_backbone_id: str) -> LLMSpec:
    if llm_backbone_id not in LLM_BACKBONES:
        raise ValueError(f"unknown LLM backbone {llm_backbone_id!r}; known: {sorted(LLM_BACKBONES)}")
    return LLM_BACKBONES[llm_backbone_id]


def padded_vocab_size(n_tokens: int, pad_to_multiple_of: int = 64) -> int:
    """Rows of the embedding / LM head after ``resize_token_embeddings(n, pad_to_multiple_of=64)``."""
    return -(-n_tokens // pad_to_multiple_of) * pad_to_multiple_of


def llm_text_config(llm_backbone_id: str, vocab_size: int, pad_token_id: int) -> LlamaConfig:
    """The ``text_config`` of a Prismatic model: Llama defaults plus the backbone's overrides."""
    spec = get_llm_spec(llm_backbone_id)
    return LlamaConfig(vocab_size=vocab_size, pad_token_id=pad_token_id, **spec.config_overrides)


def load_tokenizer(path: str | Path, model_max_length: int = 2048) -> PreTrainedTokenizerBase:
    """A Llama tokenizer that prepends BOS, pads on the right, and has ``<PAD>`` added after the base vocab.

    ``path`` is a hub id or a directory with ``tokenizer.model`` / ``tokenizer.json`` (a checkpoint, or the tiny one shipped in
    ``prismatic/assets``). Checkpoints already carry ``<PAD>``; a base tokenizer gets it appended (id = base vocab).
    """
    if not Path(path).is_dir() and (Path(path).is_absolute() or str(path).count("/") != 1):
        raise FileNotFoundError(f"tokenizer directory {str(path)!r} does not exist (nor is it a hub id org/name)")
    tokenizer = AutoTokenizer.from_pretrained(
        str(path), model_max_length=model_max_length, padding_side="right", add_bos_token=True, add_eos_token=False
    )
    if tokenizer.pad_token is None:
        tokenizer.add_special_tokens({"pad_token": PAD_TOKEN})
    return tokenizer
