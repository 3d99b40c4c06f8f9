"""The Prismatic VLM and OpenVLA as HF ``PreTrainedModel`` classes: the one implementation used for training,
checkpoints in the released layout, and inference.

Sequence layout (SPEC §1): ``[BOS] + [projected patches] + [rest of the tokens]``. With several camera views the
patches are those of each view in input order (primary, then wrist); with a proprioceptive input its one token
follows the patches: ``[BOS] + [primary patches] + [wrist patches] + [state] + [text]``. This block is spliced in
after the first *attended* token of each row, which is index 0 for right-padded training batches (as in the release) and
after the left padding for batched generation, so a row's sequence, positions and result do not depend on what
else is in the batch.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn as nn
from transformers import AutoModelForCausalLM, GenerationMixin, PreTrainedModel
from transformers import initialization as init
from transformers.cache_utils import Cache
from transformers.modeling_outputs import ModelOutput

from prismatic.models.action_heads import (HEADS_WITH_ACTION_DIM, PARALLEL_HEADS, ActionHead, build_action_head,
                                          parallel_attention_mask)
from prismatic.models.backbones.vision.featurizer import LayerScale, PrismaticVisionBackbone
from prismatic.models.configuration_prismatic import OpenVLAConfig, PrismaticConfig
from prismatic.models.decoding import ActionDecoding
from prismatic.models.policy_settings import WithPolicySettings
from prismatic.models.precision import input_dtype
from prismatic.models.projectors import ProprioProjector, build_projector
from prismatic.models.sequence import first_attended_index, splice_patches
from prismatic.vla.action_tokenizer import ActionTokenizer
from prismatic.vla.fast_tokenizer import FastActionIds
from prismatic.vla.normalization import normalize_proprio, resolve_unnorm_key, unnormalize_actions

IGNORE_INDEX = -100


@dataclass
class PrismaticCausalLMOutputWithPast(ModelOutput):
    """The LLM's output plus the projected patch features; ``attention_mask`` is the multimodal one."""

    loss: torch.FloatTensor | None = None
    logits: torch.FloatTensor | None = None
    cache: Cache | None = None
    hidden_states: tuple[torch.FloatTensor, ...] | None = None
    attentions: tuple[torch.FloatTensor, ...] | None = None
    projector_features: torch.FloatTensor | None = None
    labels: torch.LongTensor | None = None
    attention_mask: torch.LongTensor | None = None
    #: parallel heads: the placeholders' outputs for metrics (``logits`` [B, K x D, V] of ``tokens-parallel``,
    #: normalized ``actions`` [B, K, D] of ``l1``) and their targets
    action_outputs: dict[str, torch.Tensor] | None = None
    action_labels: torch.LongTensor | None = None


class PrismaticPreTrainedModel(PreTrainedModel):
    config_class = PrismaticConfig
    config: PrismaticConfig
    base_model_prefix = "model"
    main_input_name = "input_ids"
    input_modalities = ("image", "text")
    supports_gradient_checkpointing = True
    _no_split_modules = ["Block", "LlamaDecoderLayer"]
    _skip_keys_device_placement = "cache"
    _supports_sdpa = True
    _supports_flash_attn = True
    _supports_flex_attn = True

    def _init_weights(self, module: nn.Module) -> None:
        std = getattr(self.config.text_config, "initializer_range", 0.02)
        if isinstance(module, LayerScale):
            init.constant_(module.scale_factor, module.init_value)
        elif hasattr(module, "pos_embed") and hasattr(module, "patch_embed"):  # a timm VisionTransformer
            for name in ("pos_embed", "cls_token", "reg_token"):
                if getattr(module, name, None) is not None:
                    init.trunc_normal_(getattr(module, name), std=std)
        elif isinstance(module, ActionHead):
            init.normal_(module.queries, std=std)
        elif hasattr(module, "latent") and hasattr(module, "kv"):  # timm's attention-pool (MAP) head
            init.trunc_normal_(module.latent, std=module.latent_dim ** -0.5)
        else:
            super()._init_weights(module)


class PrismaticForConditionalGeneration(PrismaticPreTrainedModel, GenerationMixin):
    """Vision backbone(s) -> projector -> Llama, with KV-cached generation."""

    def __init__(self, config: PrismaticConfig) -> None:
        super().__init__(config)
        self.vision_backbone = PrismaticVisionBackbone(
            config.timm_model_ids, config.image_sizes, config.timm_model_kwargs, config.timm_override_act_layers
        )
        self.projector = build_projector(config.arch_specifier, self.vision_backbone.embed_dim, config.text_config.hidden_size)
        self.language_model = AutoModelForCausalLM.from_config(config.text_config)
        self.vocab_size = config.text_config.vocab_size
        self.post_init()

    # === HF plumbing: embeddings live in the language model ===
    def get_input_embeddings(self) -> nn.Module:
        return self.language_model.get_input_embeddings()

    def set_input_embeddings(self, value: nn.Module) -> None:
        self.language_model.set_input_embeddings(value)

    def get_output_embeddings(self) -> nn.Module:
        return self.language_model.get_output_embeddings()

    def set_output_embeddings(self, value: nn.Module) -> None:
        self.language_model.set_output_embeddings(value)

    def get_decoder(self) -> nn.Module:
        return self.language_model.get_decoder()

    @property
    def num_images(self) -> int:
        return int(getattr(self.config, "num_images_in_input", 1) or 1)

    @property
    def num_patches(self) -> int:
        """Positions the observation inserts into the sequence: every view's patches, plus the state token."""
        return self.vision_backbone.num_patches * self.num_images + int(hasattr(self, "proprio_projector"))

    def check_pixel_values(self, pixel_values: torch.Tensor) -> None:
        """Raise a clear error for pixel values the vision backbone cannot take."""
        size = self.config.image_sizes[0]
        channels = 3 * self.config.num_backbones * self.num_images
        if pixel_values.ndim != 4 or pixel_values.shape[1:] != (channels, size, size):
            views = f" ({self.num_images} camera views stacked along channels)" if self.num_images > 1 else ""
            raise ValueError(
                f"pixel_values must have shape [B, {channels}, {size}, {size}] for this model{views}, got "
                f"{tuple(pixel_values.shape)}; build them with the model's PrismaticProcessor / image processor"
            )

    def embed_images(self, pixel_values: torch.Tensor) -> torch.Tensor:
        """Projected patch embeddings ``[B, N * P, H]`` of the ``N`` views, in input order (one backbone pass)."""
        self.check_pixel_values(pixel_values)
        batch, n = pixel_values.shape[0], self.num_images
        views = pixel_values.reshape(batch * n, pixel_values.shape[1] // n, *pixel_values.shape[2:])
        runner = self.__dict__.get("_vision_runner")
        patches = (self.vision_backbone if runner is None else runner)(views)
        patches = patches.reshape(batch, n * patches.shape[1], patches.shape[2])
        return self.projector(patches.to(self.projector_dtype))  # bf16 towers may feed an fp32 projector

    @property
    def projector_dtype(self) -> torch.dtype:
        """The projector's float dtype (an int8 projector keeps float biases; a w8a8 one has no float weights and
        takes fp32)."""
        return input_dtype(self.projector)

    @contextmanager
    def vision_runner(self, runner: Callable[[torch.Tensor], torch.Tensor] | None) -> Iterator[None]:
        """Run the vision backbone through ``runner`` (e.g. its compiled version) inside the block."""
        previous = self.__dict__.get("_vision_runner")
        object.__setattr__(self, "_vision_runner", runner)  # a plain attribute: not a submodule, not in state_dict
        try:
            yield
        finally:
            object.__setattr__(self, "_vision_runner", previous)

    def embed_observation(self, pixel_values: torch.Tensor, proprio: torch.Tensor | None = None) -> torch.Tensor:
        """The block spliced in after BOS, ``[B, num_patches, H]``: projected patches, then the state token."""
        projected = self.embed_images(pixel_values)
        projector = getattr(self, "proprio_projector", None)
        if projector is None:
            if proprio is not None:
                raise ValueError("this model takes no proprio input (its config has proprio_dim=0); drop proprio")
            return projected
        dim = projector.fc1.in_features
        if proprio is None or proprio.ndim != 2 or tuple(proprio.shape) != (pixel_values.shape[0], dim):
            got = None if proprio is None else tuple(proprio.shape)
            raise ValueError(f"this model needs proprio of shape [B, {dim}] = [{pixel_values.shape[0]}, {dim}] "
                             f"(the normalized robot state), got {got}")
        state = projector(proprio.to(device=projected.device, dtype=input_dtype(projector)))
        return torch.cat([projected, state.to(projected.dtype)], dim=1)

    def forward(
        self,
        input_ids: torch.LongTensor | None = None,
        attention_mask: torch.Tensor | None = None,
        pixel_values: torch.FloatTensor | None = None,
        labels: torch.LongTensor | None = None,
        inputs_embeds: torch.FloatTensor | None = None,
        cache: Cache | None = None,
        position_ids: torch.LongTensor | None = None,
        use_cache: bool | None = None,
        output_projector_features: bool = False,
        logits_to_keep: int | torch.Tensor = 0,
        proprio: torch.FloatTensor | None = None,
        **kwargs: Any,
    ) -> PrismaticCausalLMOutputWithPast:
        past_len = cache.get_seq_length() if cache is not None else 0

        if pixel_values is None or past_len > 0:
            # Text only, or a cached decoding step (the patches are already in the cache).
            if attention_mask is not None and past_len > 0 and input_ids is not None:
                attention_mask = self._multimodal_mask(attention_mask, past_len + input_ids.shape[1])
            if attention_mask is not None and position_ids is None:
                n_new = (input_ids if input_ids is not None else inputs_embeds).shape[1]
                position_ids = (attention_mask.long().cumsum(-1) - 1).clamp(min=0)[:, -n_new:]
            out = self.language_model(
                input_ids=input_ids, attention_mask=attention_mask, position_ids=position_ids, cache=cache,
                inputs_embeds=inputs_embeds, labels=labels, use_cache=use_cache, logits_to_keep=logits_to_keep, **kwargs,
            )
            return PrismaticCausalLMOutputWithPast(
                loss=out.loss, logits=out.logits, cache=out.cache, hidden_states=out.hidden_states,
                attentions=out.attentions, attention_mask=attention_mask,
            )

        if input_ids is None:
            raise ValueError("multimodal forward needs input_ids (the prompt) together with pixel_values")
        batch = input_ids.shape[0]
        if pixel_values.shape[0] != batch:
            raise ValueError(f"got {pixel_values.shape[0]} images for {batch} prompts; pass one image per prompt")
        projected = self.embed_observation(pixel_values, proprio)
        text_embeds = self.get_input_embeddings()(input_ids)
        projected = projected.to(text_embeds.dtype)
        insert_after = first_attended_index(attention_mask, batch, input_ids.device)
        mm_embeds = splice_patches(text_embeds, projected, insert_after)

        n_patches = projected.shape[1]
        text_mask = attention_mask if attention_mask is not None else torch.ones_like(input_ids)
        patch_ones = torch.ones(batch, n_patches, dtype=text_mask.dtype, device=text_mask.device)
        mm_mask = splice_patches(text_mask, patch_ones, insert_after)
        mm_labels = None
        if labels is not None:
            patch_ignore = torch.full((batch, n_patches), IGNORE_INDEX, dtype=labels.dtype, device=labels.device)
            mm_labels = splice_patches(labels, patch_ignore, insert_after)
        if position_ids is None:
            position_ids = (mm_mask.long().cumsum(-1) - 1).clamp(min=0)

        out = self.language_model(
            inputs_embeds=mm_embeds, attention_mask=mm_mask, position_ids=position_ids, cache=cache, labels=mm_labels,
            use_cache=use_cache, logits_to_keep=logits_to_keep, **kwargs,
        )
        return PrismaticCausalLMOutputWithPast(
            loss=out.loss, logits=out.logits, cache=out.cache, hidden_states=out.hidden_states,
            attentions=out.attentions, projector_features=projected if output_projector_features else None,
            labels=mm_labels, attention_mask=mm_mask,
        )

    def _multimodal_mask(self, attention_mask: torch.Tensor, total_len: int) -> torch.Tensor:
        """``generate`` tracks a text-length mask; the cache holds ``num_patches`` more positions."""
        if attention_mask.shape[1] == total_len:
            return attention_mask
        if attention_mask.shape[1] + self.num_patches != total_len:
            raise ValueError(
                f"attention_mask has length {attention_mask.shape[1]}, expected {total_len} (multimodal) or "
                f"{total_len - self.num_patches} (text)"
            )
        batch = attention_mask.shape[0]
        ones = torch.ones(batch, self.num_patches, dtype=attention_mask.dtype, device=attention_mask.device)
        return splice_patches(attention_mask, ones, first_attended_index(attention_mask, batch, attention_mask.device))

    def prepare_inputs_for_generation(
        self,
        input_ids: torch.LongTensor,
        next_sequence_length: int | None = None,
        cache: Cache | None = None,
        attention_mask: torch.Tensor | None = None,
        pixel_values: torch.FloatTensor | None = None,
        is_first_iteration: bool | None = False,
        proprio: torch.FloatTensor | None = None,
        **kwargs: Any,
    ) -> dict[str, Any]:
        prefill = cache is None or cache.get_seq_length() == 0
        if not prefill:
            input_ids = input_ids[:, -(next_sequence_length or 1):]
        inputs = {"input_ids": input_ids, "attention_mask": attention_mask, "cache": cache,
                  "use_cache": kwargs.get("use_cache", True)}
        if prefill:
            inputs["pixel_values"] = pixel_values
            if proprio is not None:
                inputs["proprio"] = proprio
        return inputs


class OpenVLAForActionPrediction(WithPolicySettings, ActionDecoding, PrismaticForConditionalGeneration):
    """A Prismatic VLM whose last ``n_action_bins`` vocabulary ids are action bins (SPEC §2, §4)."""

    config_class = OpenVLAConfig
    config: OpenVLAConfig

    def __init__(self, config: OpenVLAConfig) -> None:
        if config.action_head in HEADS_WITH_ACTION_DIM and not config.action_dim:
            raise ValueError(f"action_head={config.action_head!r} needs action_dim (the dimensions of a chunk step)")
        if config.action_head in PARALLEL_HEADS and config.text_config._attn_implementation == "flash_attention_2":
            raise ValueError(f"action_head={config.action_head!r} decodes with a 4-D bidirectional mask, which "
                             f"flash_attention_2 does not take: use attn_implementation sdpa or eager")
        super().__init__(config)
        self.norm_stats = config.norm_stats or {}
        # The action ids sit below the padded vocab: base vocab = padded size - pad_to_multiple_of (SPEC §1).
        self._bins = ActionTokenizer(self.base_vocab_size, n_bins=config.n_action_bins)
        head = build_action_head(config.action_head, config.action_chunk, config.action_dim or 0,
                                 config.text_config.hidden_size, self.language_model.get_output_embeddings(),
                                 self.base_vocab_size - config.n_action_bins, config.n_action_bins,
                                 flow_steps=getattr(config, "flow_steps", 10),
                                 flow_context=getattr(config, "flow_context", "slots"))
        if head is not None:
            self.action_head = head
        if config.proprio_dim:
            self.proprio_projector = ProprioProjector(config.proprio_dim, config.text_config.hidden_size)
        if head is not None or config.proprio_dim:
            self.post_init()

    @property
    def action_tokenizer(self) -> ActionTokenizer | FastActionIds:
        """Normalized actions <-> LLM ids: the 256 bins (SPEC §2), or the ``fast`` head's FAST ids, built from
        ``config.fast_tokenizer`` (which the trainer sets once it has trained the tokenizer on the data)."""
        if self.config.action_head != "fast":
            return self._bins
        data = self.config.fast_tokenizer
        if data is None:
            raise ValueError("this fast-head model has no FAST tokenizer in its config (config.fast_tokenizer): "
                             "train it with the trainer (it fits one on the data) or load a checkpoint that has one")
        cached = self.__dict__.get("_fast_ids")
        if cached is None or cached[0] is not data:
            cached = self.__dict__["_fast_ids"] = (data, FastActionIds.from_dict(data, self.base_vocab_size))
        return cached[1]

    @property
    def eos_id(self) -> int:
        """The LLM's EOS (Llama-2: 2), which ends every autoregressive target (SPEC §1)."""
        return int(self.config.text_config.eos_token_id)

    @property
    def parallel(self) -> bool:
        return self.config.action_head in PARALLEL_HEADS

    @property
    def placeholder_id(self) -> int:
        """Placeholders are written as the pad id with attention 1 (their embeddings are the head's queries)."""
        return int(self.config.pad_token_id)

    def forward(self, input_ids: torch.LongTensor | None = None, attention_mask: torch.Tensor | None = None,
                pixel_values: torch.FloatTensor | None = None, labels: torch.LongTensor | None = None,
                actions: torch.FloatTensor | None = None, num_items_in_batch: torch.Tensor | None = None,
                proprio: torch.FloatTensor | None = None, **kwargs: Any) -> PrismaticCausalLMOutputWithPast:
        """The release's forward for the ``tokens`` head; one bidirectional pass over the placeholders for the
        parallel heads (``labels`` hold the action ids at the placeholders, ``actions`` the normalized targets)."""
        if not self.parallel or pixel_values is None or kwargs.get("cache") is not None:
            if num_items_in_batch is not None:
                kwargs["num_items_in_batch"] = num_items_in_batch
            return super().forward(input_ids=input_ids, attention_mask=attention_mask, pixel_values=pixel_values,
                                   labels=labels, proprio=proprio, **kwargs)
        if attention_mask is None:
            attention_mask = torch.ones_like(input_ids)
        text_actions = (input_ids == self.placeholder_id) & attention_mask.bool()
        n_actions = self.config.action_chunk * self.config.action_dim
        if (text_actions.sum(1) != n_actions).any():
            raise ValueError(f"every row needs {n_actions} placeholders (action_chunk x action_dim) after its prompt, "
                             f"got {text_actions.sum(1).tolist()}; build inputs with the model's processor / the "
                             f"RLDSBatchTransform of this head")
        batch = input_ids.shape[0]
        projected = self.embed_observation(pixel_values, proprio)
        text_embeds = self.get_input_embeddings()(input_ids)
        queries = self.action_head.queries.to(text_embeds.dtype).repeat(batch, 1)
        text_embeds = text_embeds.masked_scatter(text_actions[..., None], queries)
        insert_after = first_attended_index(attention_mask, batch, input_ids.device)
        mm_embeds = splice_patches(text_embeds, projected.to(text_embeds.dtype), insert_after)
        n_patches = projected.shape[1]
        ones = torch.ones(batch, n_patches, dtype=attention_mask.dtype, device=attention_mask.device)
        mm_mask = splice_patches(attention_mask, ones, insert_after)
        positions = splice_patches(text_actions, torch.zeros_like(ones, dtype=torch.bool), insert_after)
        position_ids = (mm_mask.long().cumsum(-1) - 1).clamp(min=0)
        mask4d = parallel_attention_mask(mm_mask, positions, mm_embeds.dtype)
        out = self.language_model.model(inputs_embeds=mm_embeds, attention_mask=mask4d, position_ids=position_ids)
        hidden = out.last_hidden_state[positions].view(batch, n_actions, -1)
        loss, outputs, action_labels = None, None, None
        context = (out.last_hidden_state, mm_mask.bool() & ~positions)  # the prefix's states, for heads that read it
        if labels is not None:
            action_labels = labels[text_actions].view(batch, n_actions)
            loss, outputs = self.action_head.loss(hidden, {"labels": action_labels, "actions": actions},
                                                  num_items_in_batch, context=context)
        else:
            outputs = self.action_head.predict(hidden, context=context)
        return PrismaticCausalLMOutputWithPast(loss=loss, attention_mask=mm_mask, action_outputs=outputs,
                                               action_labels=action_labels)

    @property
    def base_vocab_size(self) -> int:
        return self.config.text_config.vocab_size - self.config.pad_to_multiple_of

    def get_unnorm_key(self, unnorm_key: str | None) -> str:
        """``unnorm_key``, or the checkpoint's default (its policy settings') when None; SPEC §3 otherwise."""
        return resolve_unnorm_key(self.norm_stats, self.default_unnorm_key if unnorm_key is None else unnorm_key)

    def get_action_dim(self, unnorm_key: str | None = None) -> int:
        return len(self.norm_stats[self.get_unnorm_key(unnorm_key)]["action"]["q01"])

    def get_action_stats(self, unnorm_key: str | None = None) -> dict[str, Any]:
        return self.norm_stats[self.get_unnorm_key(unnorm_key)]["action"]

    def decode_actions(self, action_token_ids: np.ndarray, unnorm_key: str | None = None) -> np.ndarray:
        """Token ids ``[..., action_dim]`` (FAST: generated rows ``[B, L]`` -> ``[B, K, D]``) -> un-normalized
        actions with the dataset's statistics and mask."""
        normalized = self.action_tokenizer.decode(action_token_ids)
        return unnormalize_actions(normalized, self.get_action_stats(unnorm_key))

    # === Inference ===
    @torch.inference_mode()
    def predict_action(
        self,
        input_ids: torch.LongTensor | None = None,
        pixel_values: torch.FloatTensor | None = None,
        attention_mask: torch.Tensor | None = None,
        unnorm_key: str | None = None,
        use_generate: bool = False,
        static_cache: bool = False,
        proprio: np.ndarray | torch.Tensor | None = None,
        compile: bool = False,
        **generate_kwargs: Any,
    ) -> np.ndarray:
        """Greedy action prediction, un-normalized with the statistics of ``unnorm_key`` (SPEC §4).

        One prompt gives an array of shape ``(action_dim,)`` as in the release; a batch of ``B`` prompts (any
        padding) gives ``(B, action_dim)``, each row equal to its single call. ``generate_kwargs`` other than
        ``do_sample=False`` (or ``use_generate=True``) route through HF ``generate``. ``static_cache=True`` decodes
        greedily with a preallocated KV cache (:meth:`greedy_action_tokens`; the same ids); parallel heads decode in
        one forward pass and ignore it. A model with several camera views takes them stacked in ``pixel_values``
        (``processor(prompt, [primary, wrist])``); one with ``proprio_dim`` takes the raw robot state ``proprio``
        (``(P,)`` or ``(B, P)``), normalized here with the ``proprio`` statistics of ``unnorm_key``.
        ``compile=True`` runs the vision backbone and the decode step compiled on a static cache
        (:mod:`prismatic.models.decoding`; the first call per batch size compiles, the ids are the eager ones).
        """
        if input_ids is None or pixel_values is None:
            raise ValueError("predict_action needs input_ids and pixel_values (use the model's PrismaticProcessor)")
        key = self.get_unnorm_key(unnorm_key)
        action_dim, chunk = self.get_action_dim(key), self.config.action_chunk
        if self.parallel and action_dim != self.config.action_dim:
            raise ValueError(f"unnorm_key {key!r} has {action_dim}-D actions but this {self.config.action_head} head "
                             f"predicts {self.config.action_dim}-D ones; pick the statistics it was trained with")
        ids, mask = self._left_align(input_ids, attention_mask)
        pixel_values = pixel_values.to(device=self.device, dtype=self.vision_dtype)
        state = self.normalized_proprio(proprio, key, ids.shape[0])
        if state is not None:
            generate_kwargs["proprio"] = state
        decoder = self.compiled_decoder() if compile else None
        if self.parallel:
            with self.vision_runner(decoder.vision) if decoder else nullcontext():
                normalized = self.parallel_actions(ids, mask, pixel_values, proprio=state)
            actions = unnormalize_actions(normalized, self.get_action_stats(key))
        else:
            # FAST: at most one id per DCT coefficient, then EOS, and the loop stops once every row has ended
            fast = self.config.action_head == "fast"
            n_tokens, stop = (chunk * action_dim + 1, self.eos_id) if fast else (chunk * action_dim, None)
            sampling = {k: v for k, v in generate_kwargs.items()
                        if not (k == "do_sample" and v is False) and k != "proprio"}
            if use_generate or sampling:
                if static_cache or compile:
                    raise ValueError("static_cache=True and compile=True are the greedy decoder's; drop "
                                     "use_generate and sampling options, or those")
                tokens = self.generate_action_tokens(ids, mask, pixel_values, n_tokens, stop_id=stop,
                                                     **generate_kwargs)
            elif decoder is not None:
                with self.vision_runner(decoder.vision):
                    tokens = decoder.tokens(ids, mask, pixel_values, n_tokens, proprio=state, stop_id=stop)
            else:
                tokens = self.greedy_action_tokens(ids, mask, pixel_values, n_tokens, static_cache=static_cache,
                                                   proprio=state, stop_id=stop)
            tokens = tokens.cpu().numpy()
            actions = self.decode_actions(tokens if fast else tokens.reshape(-1, chunk, action_dim), key)
        if chunk == 1:
            actions = actions[:, 0]  # the release's (B, D)
        return actions[0] if actions.shape[0] == 1 and input_ids.shape[0] == 1 else actions

    def normalized_proprio(self, proprio: np.ndarray | torch.Tensor | None, unnorm_key: str, batch: int
                           ) -> torch.Tensor | None:
        """The raw state ``(P,)`` / ``(B, P)`` normalized with the dataset's ``proprio`` statistics, ``[B, P]``."""
        key = self.proprio_key(unnorm_key)
        state = normalize_proprio(proprio, self.norm_stats[key], key, self.config.proprio_dim, batch)
        return None if state is None else torch.as_tensor(state, dtype=torch.float32, device=self.device)

    @torch.inference_mode()
    def parallel_actions(self, ids: torch.LongTensor, mask: torch.Tensor, pixel_values: torch.FloatTensor,
                         proprio: torch.Tensor | None = None) -> np.ndarray:
        """Normalized actions ``[B, K, D]`` of a parallel head in one forward pass over appended placeholders."""
        n = self.config.action_chunk * self.config.action_dim
        holders = torch.full((ids.shape[0], n), self.placeholder_id, dtype=ids.dtype, device=ids.device)
        ids = torch.cat([ids, holders], dim=1)
        mask = torch.cat([mask, torch.ones_like(holders, dtype=mask.dtype)], dim=1)
        out = self(input_ids=ids, attention_mask=mask, pixel_values=pixel_values, proprio=proprio).action_outputs
        if "tokens" in out:
            return self.action_tokenizer.decode(out["tokens"].cpu().numpy())
        return out["actions"].float().cpu().numpy()

    @property
    def vision_dtype(self) -> torch.dtype:
        return self.vision_backbone.featurizer.patch_embed.proj.weight.dtype
