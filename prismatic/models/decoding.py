"""Greedy decoding of action tokens: the eager KV-cached loop, and a compiled one on a static cache.

Both give ``generate(do_sample=False)``'s ids. The compiled decoder (``predict_action(..., compile=True)``) runs the
prompt's prefill eagerly (prompt lengths vary) and compiles what has fixed shapes:

- the vision backbone, ``[B, views * 3 * n_backbones, H, W]``: one graph per batch size;
- the single-token decode step on a :class:`~transformers.StaticCache` of a fixed length (``num_patches +
  max_prompt_tokens + n_tokens``, whatever the prompt), with a 2-D attention mask of that length (zeros past the
  prompt's end until the step reaches them): one graph per batch size, reused for every prompt and every step.

On CUDA the graphs are compiled with ``mode="reduce-overhead"`` (CUDA graphs: one replay per decode step instead of
hundreds of kernel launches); on the CPU with inductor's default mode (fused elementwise ops).
"""

from __future__ import annotations

from typing import Any

import torch
from transformers.cache_utils import StaticCache

#: Prompt tokens the compiled decoder's static cache leaves room for (the release's prompts are about 20-30).
DEFAULT_MAX_PROMPT_TOKENS = 128


def align_prompts(input_ids: torch.LongTensor, attention_mask: torch.Tensor | None, space_id: int, pad_id: int
                  ) -> tuple[torch.LongTensor, torch.Tensor]:
    """Rows as lists of real tokens, each ending in the "▁" token (SPEC §1), re-packed with left padding.

    The release appends 29871 to ``input_ids`` but forgets the mask; here both grow together, and rows of a batch
    may have any padding on input.
    """
    if attention_mask is None:
        attention_mask = torch.ones_like(input_ids)
    rows = [ids[m.bool()].tolist() for ids, m in zip(input_ids, attention_mask)]
    rows = [r if r and r[-1] == space_id else r + [space_id] for r in rows]
    width = max(len(r) for r in rows)
    ids = torch.full((len(rows), width), pad_id, dtype=torch.long)
    mask = torch.zeros((len(rows), width), dtype=torch.long)
    for b, r in enumerate(rows):
        ids[b, width - len(r):] = torch.tensor(r, dtype=torch.long)
        mask[b, width - len(r):] = 1
    return ids.to(input_ids.device), mask.to(input_ids.device)


@torch.inference_mode()
def greedy_tokens(model: Any, input_ids: torch.LongTensor, attention_mask: torch.Tensor,
                  pixel_values: torch.FloatTensor, n_tokens: int, static_cache: bool = False,
                  proprio: torch.Tensor | None = None, stop_id: int | None = None) -> torch.LongTensor:
    """Exactly ``n_tokens`` greedy tokens per row of *aligned* inputs: one prefill, then a KV-cached argmax loop.

    With ``stop_id`` (the FAST head's EOS) at most ``n_tokens``: the loop ends once every row has emitted it, and a
    row that ended first is padded with it (``generate``'s convention), so ``[B, <= n_tokens]`` comes back."""
    cache = None
    if static_cache:
        total = input_ids.shape[1] + model.num_patches + n_tokens
        cache = StaticCache(config=model.config.text_config, max_cache_len=total)
    out = model(input_ids=input_ids, attention_mask=attention_mask, pixel_values=pixel_values, use_cache=True,
                cache=cache, logits_to_keep=1, proprio=proprio)
    cache, mask = out.cache, out.attention_mask
    next_tok = out.logits[:, -1].argmax(dim=-1)
    tokens = [next_tok]
    stopper = _Stopper(stop_id, next_tok)
    ones = torch.ones(mask.shape[0], 1, dtype=mask.dtype, device=mask.device)
    for _ in range(n_tokens - 1):
        if stopper.all_stopped():
            break
        mask = torch.cat([mask, ones], dim=1)
        position_ids = mask.long().sum(dim=1, keepdim=True) - 1
        step = model.language_model(input_ids=next_tok[:, None], attention_mask=mask, position_ids=position_ids,
                                    cache=cache, use_cache=True)
        cache = step.cache
        next_tok = stopper.update(step.logits[:, -1].argmax(dim=-1))
        tokens.append(next_tok)
    return torch.stack(tokens, dim=1)


class _Stopper:
    """Which rows have emitted ``stop_id`` (None: never stop early); later ids of a stopped row become it."""

    def __init__(self, stop_id: int | None, first: torch.Tensor) -> None:
        self.stop_id = stop_id
        self.done = None if stop_id is None else first == stop_id

    def update(self, next_tok: torch.Tensor) -> torch.Tensor:
        if self.stop_id is None:
            return next_tok
        next_tok = torch.where(self.done, torch.full_like(next_tok, self.stop_id), next_tok)
        self.done = self.done | (next_tok == self.stop_id)
        return next_tok

    def all_stopped(self) -> bool:
        return self.done is not None and bool(self.done.all())  # one host sync per step, only with a stop id


class CompiledDecoder:
    """``torch.compile``'d vision backbone and decode step of one model, with a static KV cache per batch size.

    Built once per model (:meth:`OpenVLAForActionPrediction.compiled_decoder`); the first call at each batch size
    compiles (seconds to minutes), later calls replay the graphs. Prompts longer than ``max_prompt_tokens`` are
    refused with an error naming the limit (a longer static cache would be a new graph).
    """

    def __init__(self, model: Any, max_prompt_tokens: int = DEFAULT_MAX_PROMPT_TOKENS, mode: str | None = None
                 ) -> None:
        self.model = model
        self.max_prompt_tokens = max_prompt_tokens
        self.mode = mode or ("reduce-overhead" if model.device.type == "cuda" else "default")
        self.vision = torch.compile(model.vision_backbone, dynamic=False, mode=self.mode)
        self._step = torch.compile(self._decode_step, dynamic=False, mode=self.mode)
        self._caches: dict[tuple[int, int], StaticCache] = {}

    def _decode_step(self, token: torch.Tensor, position_ids: torch.Tensor, mask: torch.Tensor,
                     cache: StaticCache) -> torch.Tensor:
        out = self.model.language_model(input_ids=token, attention_mask=mask, position_ids=position_ids,
                                        cache=cache, use_cache=True, logits_to_keep=1)
        return out.logits[:, -1].argmax(dim=-1)

    def cache_len(self, n_tokens: int) -> int:
        return self.model.num_patches + self.max_prompt_tokens + n_tokens

    def _cache(self, batch: int, length: int) -> StaticCache:
        """One preallocated cache per (batch, length), reset between calls (fixed addresses for CUDA graphs)."""
        cache = self._caches.get((batch, length))
        if cache is None:
            cache = self._caches[(batch, length)] = StaticCache(config=self.model.config.text_config,
                                                                max_cache_len=length)
        else:
            cache.reset()
        return cache

    @torch.inference_mode()
    def tokens(self, input_ids: torch.LongTensor, attention_mask: torch.Tensor, pixel_values: torch.FloatTensor,
               n_tokens: int, proprio: torch.Tensor | None = None, stop_id: int | None = None) -> torch.LongTensor:
        """The same ids as :func:`greedy_tokens` for aligned inputs (``stop_id`` included)."""
        batch, prompt = input_ids.shape
        if prompt > self.max_prompt_tokens:
            raise ValueError(f"the prompt has {prompt} tokens, over the compiled decoder's max_prompt_tokens="
                             f"{self.max_prompt_tokens}; shorten the instruction or rebuild the decoder with "
                             f"model.compiled_decoder(max_prompt_tokens=...)")
        length = self.cache_len(n_tokens)
        cache = self._cache(batch, length)
        out = self.model(input_ids=input_ids, attention_mask=attention_mask, pixel_values=pixel_values,
                         use_cache=True, cache=cache, logits_to_keep=1, proprio=proprio)
        prefix = out.attention_mask
        mask = torch.zeros(batch, length, dtype=prefix.dtype, device=prefix.device)
        mask[:, : prefix.shape[1]] = prefix
        mask[:, prefix.shape[1]: prefix.shape[1] + n_tokens] = 1  # the causal mask hides each step's future
        position_ids = prefix.long().sum(dim=1, keepdim=True) - 1
        next_tok = out.logits[:, -1].argmax(dim=-1)
        tokens = [next_tok]
        stopper = _Stopper(stop_id, next_tok)
        for _ in range(n_tokens - 1):
            if stopper.all_stopped():
                break
            position_ids = position_ids + 1
            next_tok = stopper.update(self._step(next_tok[:, None], position_ids, mask, cache).clone())
            tokens.append(next_tok)  # cloned: CUDA graphs reuse their output buffer
        return torch.stack(tokens, dim=1)


class ActionDecoding:
    """The decoders of :class:`~prismatic.models.modeling_prismatic.OpenVLAForActionPrediction` (a mixin: ``self``
    is the model): aligned prompts, the greedy loop, the compiled decoder and HF ``generate``."""

    def _left_align(self, input_ids: torch.LongTensor, attention_mask: torch.Tensor | None
                    ) -> tuple[torch.LongTensor, torch.Tensor]:
        pad = self.config.pad_token_id if self.config.pad_token_id is not None else 0
        return align_prompts(input_ids, attention_mask, self.config.space_token_id, pad)

    @torch.inference_mode()
    def greedy_action_tokens(
        self, input_ids: torch.LongTensor, attention_mask: torch.Tensor, pixel_values: torch.FloatTensor, n_tokens: int,
        static_cache: bool = False, proprio: torch.FloatTensor | None = None, stop_id: int | None = None,
    ) -> torch.LongTensor:
        """Exactly ``n_tokens`` greedy tokens per row (up to ``n_tokens`` ending at ``stop_id`` when given): one
        prefill, then a KV-cached argmax loop.

        Expects *aligned* inputs, as :meth:`predict_action` passes them: each row's real tokens ending in the "▁"
        token (SPEC §1), left-padded (:meth:`_left_align`). Raw processor output lacks the "▁" and gives different
        tokens; call :meth:`predict_action` (``static_cache=True`` included) unless the inputs are aligned already.
        This is ``generate(do_sample=False, max_new_tokens=n)`` without its per-step machinery (logits processors,
        stopping criteria, input re-preparation); the ids are the same. ``static_cache`` preallocates the KV cache
        for the whole sequence (fixed shapes, the precondition for compiling the decoder step).
        """
        return greedy_tokens(self, input_ids, attention_mask, pixel_values, n_tokens, static_cache, proprio, stop_id)

    def compiled_decoder(self, max_prompt_tokens: int = DEFAULT_MAX_PROMPT_TOKENS) -> CompiledDecoder:
        """The model's compiled vision backbone and decode step (built on first use, then kept)."""
        decoder = self.__dict__.get("_compiled_decoder")
        if decoder is None or decoder.max_prompt_tokens != max_prompt_tokens:
            decoder = CompiledDecoder(self, max_prompt_tokens)
            object.__setattr__(self, "_compiled_decoder", decoder)  # not a submodule: the state dict is unchanged
        return decoder

    @torch.inference_mode()
    def generate_action_tokens(
        self, input_ids: torch.LongTensor, attention_mask: torch.Tensor, pixel_values: torch.FloatTensor, n_tokens: int,
        stop_id: int | None = None, **generate_kwargs: Any,
    ) -> torch.LongTensor:
        """The same tokens through HF ``generate`` (for sampling or other generation options; ``proprio`` may be
        among them): exactly ``n_tokens``, or up to ``n_tokens`` ending at ``stop_id`` (rows padded with it)."""
        generate_kwargs = {"do_sample": False, **generate_kwargs}
        length = {"min_new_tokens": n_tokens} if stop_id is None else {"eos_token_id": stop_id}
        generated = self.generate(
            input_ids=input_ids, attention_mask=attention_mask, pixel_values=pixel_values, max_new_tokens=n_tokens,
            pad_token_id=self.config.pad_token_id if stop_id is None else stop_id, **length, **generate_kwargs,
        )
        return generated[:, input_ids.shape[1]:]
