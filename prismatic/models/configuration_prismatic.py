"""HF configs for Prismatic VLMs and OpenVLA, field for field those of the released ``config.json`` (SPEC §4).

Fields absent from a released file take the values the release derives from ``vision_backbone_id``; a
``text_config`` that holds only ``vocab_size`` / ``pad_token_id`` is completed with ``LlamaConfig`` defaults,
which are Llama-2 7B's. ``timm_model_kwargs`` is ours (tiny variants of the same timm classes); the release
has no such field and loads with it empty.
"""

from __future__ import annotations

from typing import Any

from transformers import AutoConfig, PreTrainedConfig
from transformers.configuration_utils import SubConfigSpec

from prismatic.models.backbones.vision.featurizer import get_vision_specs


class PrismaticConfig(PreTrainedConfig):
    """Architecture of a Prismatic VLM: vision backbone(s), projector, Llama text model."""

    model_type = "prismatic"
    sub_configs_defaults = {"text_config": SubConfigSpec(config_class=AutoConfig, model_type="llama")}

    vision_backbone_id: str = "siglip-vit-so400m"
    llm_backbone_id: str = "vicuna-v15-7b"
    arch_specifier: str = "no-align+gelu-mlp"
    use_fused_vision_backbone: bool | None = None
    image_resize_strategy: str = "letterbox"
    text_config: dict | PreTrainedConfig | None = None
    llm_max_length: int = 2048
    pad_token_id: int | None = 32000
    pad_to_multiple_of: int = 64
    output_projector_states: bool = False
    timm_model_ids: list[str] | None = None
    timm_override_act_layers: list[str | None] | None = None
    image_sizes: list[int] | None = None
    timm_model_kwargs: list[dict[str, Any]] | None = None
    hf_llm_id: str | None = None
    tie_word_embeddings: bool = False
    #: camera views per observation (1 in the release): each goes through the same vision backbone and their
    #: patches are concatenated in input order (primary first, then wrist); ``pixel_values`` stack them along
    #: channels, ``[B, num_images_in_input * 3 * n_backbones, H, W]``
    num_images_in_input: int = 1

    def __post_init__(self, **kwargs: Any) -> None:
        specs = None
        if self.timm_model_ids is None or self.image_sizes is None:
            specs = get_vision_specs(self.vision_backbone_id)
        if self.timm_model_ids is None:
            self.timm_model_ids = [s.timm_model_id for s in specs]
        if self.image_sizes is None:
            self.image_sizes = [s.image_size for s in specs]
        if self.timm_model_kwargs is None:
            known = get_vision_specs(self.vision_backbone_id) if self._is_known_backbone() else None
            self.timm_model_kwargs = [dict(s.timm_kwargs) for s in known] if known else [{} for _ in self.timm_model_ids]
        if self.timm_override_act_layers is None:
            self.timm_override_act_layers = [None] * len(self.timm_model_ids)
        if self.use_fused_vision_backbone is None:
            self.use_fused_vision_backbone = len(self.timm_model_ids) == 2
        if self.use_fused_vision_backbone != (len(self.timm_model_ids) == 2):
            raise ValueError(
                f"use_fused_vision_backbone={self.use_fused_vision_backbone} but timm_model_ids={self.timm_model_ids}"
            )
        if isinstance(self.text_config, dict):
            self.text_config = {"model_type": "llama", **self.text_config}
        super().__post_init__(**kwargs)

    def _is_known_backbone(self) -> bool:
        try:
            get_vision_specs(self.vision_backbone_id)
        except ValueError:
            return False
        return True

    @property
    def num_backbones(self) -> int:
        return len(self.timm_model_ids)


class OpenVLAConfig(PrismaticConfig):
    """A Prismatic VLM that predicts ``n_action_bins``-bin action tokens, with its dataset statistics."""

    model_type = "openvla"

    norm_stats: dict[str, Any] | None = None
    n_action_bins: int = 256
    #: the id of the bare "▁" piece that follows ``Out:`` before the action tokens (29871 for Llama-2; ours: the
    #: release hard-codes it, tiny tokenizers have their own)
    space_token_id: int = 29871
    #: how actions are decoded (prismatic.models.action_heads): tokens (the release) | fast | tokens-parallel | l1 | flow
    action_head: str = "tokens"
    #: the flow head's integration steps at inference (pi0's 10; a released config without it loads with 10)
    flow_steps: int = 10
    #: what the flow head reads: the placeholders' states (slots) or the prefix through cross-attention (prefix)
    flow_context: str = "slots"
    #: the ``fast`` head's trained tokenizer (prismatic.vla.fast_tokenizer.FastTokenizer.to_dict: settings and BPE
    #: merges, tens of kB), kept in config.json so every path that saves or loads a config carries it
    fast_tokenizer: dict[str, Any] | None = None
    #: actions per query (K); the released model predicts one
    action_chunk: int = 1
    #: action dimensions (D) of the parallel heads' placeholders and of FAST chunks (tokens reads the statistics)
    action_dim: int | None = None
    #: proprioceptive state dimensions (0 in the release: no state input). The normalized state is projected to
    #: one token by a small MLP, placed right after the image patches (SPEC §1 layout: BOS, patches, state, text)
    proprio_dim: int = 0
