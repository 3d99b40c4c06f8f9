"""Action heads: how the VLA turns the LLM's output into an action chunk of ``K`` steps of ``D`` dimensions.

- ``tokens`` (the release): the ``K x D`` action tokens are generated one at a time (``K x D`` LLM passes).
- ``fast`` (pi0-FAST): the chunk compressed into FAST ids (:mod:`prismatic.vla.fast_tokenizer`: DCT, rounding,
  BPE trained on the data), generated one at a time until EOS, usually far fewer than ``K x D``.
- ``tokens-parallel``: the prompt is followed by ``K x D`` *placeholder* positions, decoded in one pass; each
  placeholder's logits over the 256 action bins give its token.
- ``l1``: the same placeholders; their final hidden states go through an MLP to ``K x D`` continuous normalized
  actions, trained with L1 (OpenVLA-OFT's best recipe).
- ``flow``: the same placeholders' states condition a flow-matching velocity field (pi0's action expert, here an
  MLP per chunk step): trained to regress the velocity from noisy chunks to the target, and at inference the chunk
  is integrated from noise in ``flow_steps`` Euler steps, the VLM's pass done once.

Placeholders enter as **learned query embeddings**, one per slot (``K x D`` of them, owned by the head): they carry
no content about the answer, only which chunk step and action dimension a slot stands for. OpenVLA-OFT feeds
zeros instead; we measured that on a small LLM zeros leave every slot identical after the first layer (a zero input
gives zero queries, keys and values, so each slot averages the same values): the tiny model's L1 head then sat at a
normalized L1 of about 0.5 for 200 steps, where learned queries break the symmetry from the first step. In the attention mask
(:func:`parallel_attention_mask`, handed to stock transformers as a 4-D additive mask) the prompt stays causal and
never sees the placeholders, while every placeholder sees the whole prompt and every other placeholder of its
row: the chunk is decoded jointly, bidirectionally.

A new head implements :class:`ActionHead`: ``loss(hidden, batch)`` for training and
``predict(hidden)`` for inference, both on the placeholders' final hidden states ``[B, K x D, H]``, and gets a
branch in :func:`build_action_head`. The model, the data pipeline and the server do not change.
"""

from __future__ import annotations

import math
from typing import Callable

import torch
import torch.nn as nn
import torch.nn.functional as F

from prismatic.models.precision import input_dtype

HEADS = ("tokens", "fast", "tokens-parallel", "l1", "flow")
PARALLEL_HEADS = ("tokens-parallel", "l1", "flow")
#: the heads generated one id at a time by the LM head, ending in EOS (no module of their own)
AUTOREGRESSIVE_HEADS = ("tokens", "fast")
#: the heads whose config names the action dimension D (``tokens`` reads it from the statistics)
HEADS_WITH_ACTION_DIM = (*PARALLEL_HEADS, "fast")
#: the heads whose actions are continuous (their own modules, not the LM head, make them)
CONTINUOUS_HEADS = ("l1", "flow")
#: integration steps of the flow head at inference (pi0's 10)
DEFAULT_FLOW_STEPS = 10
#: what the flow head is conditioned on: the placeholders' final states (``slots``), or the prefix's (image patches,
#: state and prompt) read through a cross-attention from one learned query per chunk step (``prefix``)
FLOW_CONTEXTS = ("slots", "prefix")
#: ``(states [B, L, H], mask [B, L])``: the final hidden states of the whole sequence, mask True on the prefix's real
#: positions (not the placeholders, not padding); what a head may read besides the slots
Context = tuple[torch.Tensor, torch.Tensor]


def check_head(name: str) -> str:
    if name not in HEADS:
        raise ValueError(f"unknown action_head {name!r}; choose one of {HEADS}")
    return name


def parallel_attention_mask(attention_mask: torch.Tensor, action_positions: torch.Tensor, dtype: torch.dtype
                            ) -> torch.Tensor:
    """The 4-D additive mask ``[B, 1, L, L]`` of a parallel-decoding sequence.

    ``attention_mask`` ``[B, L]`` is 1 on real positions (prompt, patches and placeholders), ``action_positions``
    ``[B, L]`` is True on the placeholders. Query i may attend key j when j is real and either j <= i (causal) or
    both are placeholders; every position also sees itself, so padded rows never softmax over nothing.
    """
    real = attention_mask.bool()
    length = real.shape[1]
    causal = torch.ones(length, length, dtype=torch.bool, device=real.device).tril()
    allowed = causal[None] & real[:, None, :]
    allowed = allowed | (action_positions[:, :, None] & action_positions[:, None, :])
    allowed = allowed | torch.eye(length, dtype=torch.bool, device=real.device)[None]
    mask = torch.zeros(allowed.shape, dtype=dtype, device=real.device)
    mask.masked_fill_(~allowed, torch.finfo(dtype).min)
    return mask[:, None]


class ActionHead(nn.Module):
    """Maps the placeholders' final hidden states ``[B, K x D, H]`` to actions; see the module docstring.

    ``queries`` ``[K x D, H]`` are the placeholders' input embeddings."""

    def __init__(self, chunk: int, action_dim: int, hidden_size: int) -> None:
        super().__init__()
        self.chunk, self.action_dim = chunk, action_dim
        self.queries = nn.Parameter(torch.randn(chunk * action_dim, hidden_size) * 0.02)

    def loss(self, hidden: torch.Tensor, targets: dict[str, torch.Tensor], num_items: torch.Tensor | None,
             context: Context | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Summed loss over the batch divided by ``num_items`` (mean when None), and outputs for metrics."""
        raise NotImplementedError

    def predict(self, hidden: torch.Tensor, context: Context | None = None) -> dict[str, torch.Tensor]:
        """``{"tokens": [B, K, D]}`` or ``{"actions": [B, K, D]}`` (normalized)."""
        raise NotImplementedError


class ParallelTokenHead(ActionHead):
    """The LM head's logits over the action bins at each placeholder (no new parameters)."""

    def __init__(self, chunk: int, action_dim: int, hidden_size: int, lm_head: Callable[[torch.Tensor], torch.Tensor],
                 first_action_id: int, n_action_ids: int) -> None:
        super().__init__(chunk, action_dim, hidden_size)
        self._lm_head = [lm_head]  # not a submodule: the weights belong to the language model
        self.first, self.n = first_action_id, n_action_ids

    def logits(self, hidden: torch.Tensor) -> torch.Tensor:
        return self._lm_head[0](hidden)

    def loss(self, hidden, targets, num_items, context=None):
        logits = self.logits(hidden).float()
        labels = targets["labels"]
        loss = F.cross_entropy(logits.flatten(0, 1), labels.flatten(), reduction="sum")
        return loss / (num_items if num_items is not None else labels.numel()), {"logits": logits}

    def predict(self, hidden, context=None):
        bins = self.logits(hidden)[..., self.first:self.first + self.n]
        tokens = bins.argmax(dim=-1) + self.first
        return {"tokens": tokens.view(hidden.shape[0], self.chunk, self.action_dim)}


class L1RegressionHead(ActionHead):
    """An MLP from each chunk step's ``D`` placeholder states (concatenated, ``D x H``) to its ``D`` actions.

    LayerNorm -> Linear(D H, W) -> GELU -> [Linear(W, W) -> GELU] x ``depth - 1`` -> Linear(W, D), with ``W`` the
    LLM width: about 150 M parameters on Llama-2 7B with 7-D actions, as OpenVLA-OFT's head.
    """

    def __init__(self, chunk: int, action_dim: int, hidden_size: int, width: int | None = None, depth: int = 2
                 ) -> None:
        super().__init__(chunk, action_dim, hidden_size)
        width = width or hidden_size
        layers: list[nn.Module] = [nn.LayerNorm(action_dim * hidden_size), nn.Linear(action_dim * hidden_size, width),
                                   nn.GELU()]
        for _ in range(depth - 1):
            layers += [nn.Linear(width, width), nn.GELU()]
        layers.append(nn.Linear(width, action_dim))
        self.mlp = nn.Sequential(*layers)

    def _actions(self, hidden: torch.Tensor) -> torch.Tensor:
        steps = hidden.reshape(hidden.shape[0], self.chunk, self.action_dim * hidden.shape[-1])
        return self.mlp(steps.to(input_dtype(self.mlp))).float()

    def loss(self, hidden, targets, num_items, context=None):
        pred = self._actions(hidden)
        target = targets["actions"].view_as(pred).float()
        loss = (pred - target).abs().sum()
        return loss / (num_items if num_items is not None else target.numel()), {"actions": pred}

    def predict(self, hidden, context=None):
        return {"actions": self._actions(hidden).clamp(-1, 1)}


class FlowMatchingHead(ActionHead):
    """Flow matching (pi0, Black et al. 2024) conditioned on the placeholders' states.

    With the target chunk ``a`` (normalized), noise ``e`` and time ``t`` in (0, 1] drawn with more weight near the
    noisy end (``0.999 Beta(1.5, 1) + 0.001``, one per sample), ``x_t = t e + (1 - t) a`` and the head regresses
    the velocity ``e - a`` (mean squared error). The velocity field of chunk step ``k`` is an MLP on the sum of
    three embeddings: step ``k``'s ``D`` placeholder states (concatenated, as the l1 head reads them), ``x_t[k]``,
    and a sinusoidal embedding of ``t``. Inference starts from noise at ``t = 1`` and takes ``steps`` Euler steps
    to ``t = 0``; the VLM runs once, each step only this MLP. Its noise comes from a generator seeded with
    ``seed``, the same for every row of a batch, so a query's chunk is a function of its inputs alone (a deterministic
policy, as the other heads are).

    With ``context="prefix"`` the step's conditioning vector is read from the prefix instead (pi0's action expert
    attends to the VLM's prefix): one learned query per chunk step cross-attends to the final states of the image
    patches, the state and the prompt (LayerNorm + Linear to ``W``, ``W / 64`` heads); the placeholders stay in the
    sequence, so the two contexts cost one VLM pass alike and differ only in what the field reads.
    """

    def __init__(self, chunk: int, action_dim: int, hidden_size: int, steps: int = DEFAULT_FLOW_STEPS,
                 width: int | None = None, depth: int = 2, seed: int = 0, context: str = "slots") -> None:
        super().__init__(chunk, action_dim, hidden_size)
        if steps < 1:
            raise ValueError(f"flow_steps must be >= 1, got {steps}")
        if context not in FLOW_CONTEXTS:
            raise ValueError(f"unknown flow_context {context!r}; choose one of {FLOW_CONTEXTS}")
        width = width or hidden_size
        self.steps, self.seed, self.width, self.context = steps, seed, width, context
        if context == "slots":
            self.condition = nn.Sequential(nn.LayerNorm(action_dim * hidden_size),
                                           nn.Linear(action_dim * hidden_size, width))
        else:
            self.step_queries = nn.Parameter(torch.randn(chunk, width) * 0.02)
            self.prefix = nn.Sequential(nn.LayerNorm(hidden_size), nn.Linear(hidden_size, width))
            self.cross = nn.MultiheadAttention(width, max(1, width // 64), batch_first=True)
        self.noisy_actions = nn.Linear(action_dim, width)
        self.time = nn.Sequential(nn.Linear(width, width), nn.GELU(), nn.Linear(width, width))
        layers: list[nn.Module] = [nn.GELU()]
        for _ in range(depth - 1):
            layers += [nn.Linear(width, width), nn.GELU()]
        layers.append(nn.Linear(width, action_dim))
        self.mlp = nn.Sequential(*layers)

    def _time_features(self, t: torch.Tensor) -> torch.Tensor:
        """``[...]`` times -> ``[..., width]`` sines and cosines over periods from 4e-3 to 4 (pi0's)."""
        half = self.width // 2
        fraction = torch.linspace(0.0, 1.0, half, device=t.device, dtype=torch.float32)
        period = 4e-3 * (4.0 / 4e-3) ** fraction
        angles = t.float()[..., None] / period * (2 * math.pi)
        features = torch.cat([angles.sin(), angles.cos()], dim=-1)
        return F.pad(features, (0, self.width - 2 * half))

    def conditions(self, hidden: torch.Tensor, context: Context | None = None) -> torch.Tensor:
        """One conditioning vector per chunk step ``[B, K, W]``: from the placeholders' states ``[B, K x D, H]``, or
        (``prefix``) read from ``context`` by the steps' queries."""
        if self.context == "slots":
            steps = hidden.reshape(hidden.shape[0], self.chunk, self.action_dim * hidden.shape[-1])
            return self.condition(steps.to(input_dtype(self.condition)))
        if context is None:
            raise ValueError("the prefix-conditioned flow head needs the sequence's states (context)")
        states, mask = context
        keys = self.prefix(states.to(input_dtype(self.prefix)))
        queries = self.step_queries.to(keys.dtype)[None].expand(states.shape[0], -1, -1)
        read, _ = self.cross(queries, keys, keys, key_padding_mask=~mask.bool(), need_weights=False)
        return read

    def velocity(self, conditions: torch.Tensor, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """The velocity ``[B, K, D]`` at noisy chunks ``x`` ``[B, K, D]`` and times ``t`` ``[B]``."""
        dtype = input_dtype(self.mlp)
        time = self.time(self._time_features(t).to(dtype))[:, None]
        return self.mlp(conditions + self.noisy_actions(x.to(dtype)) + time).float()

    def loss(self, hidden, targets, num_items, context=None):
        conditions = self.conditions(hidden, context)
        target = targets["actions"].view(hidden.shape[0], self.chunk, self.action_dim).float()
        noise = torch.randn_like(target)
        beta = torch.distributions.Beta(torch.tensor(1.5, device=target.device), torch.tensor(1.0, device=target.device))
        t = beta.sample((target.shape[0],)) * 0.999 + 0.001
        x = t[:, None, None] * noise + (1 - t[:, None, None]) * target
        v = self.velocity(conditions, x, t)
        loss = (v - (noise - target)).square().sum()
        # the clean chunk this velocity points to, x_t - t v: what the metrics read as the head's actions
        estimate = (x - t[:, None, None] * v).detach()
        return loss / (num_items if num_items is not None else target.numel()), {"actions": estimate}

    def predict(self, hidden, context=None):
        conditions = self.conditions(hidden, context)
        # one draw shared by every row: a row's chunk does not depend on the batch it is queried in
        generator = torch.Generator(device=hidden.device).manual_seed(self.seed)
        x = torch.randn(1, self.chunk, self.action_dim, generator=generator, device=hidden.device)
        x = x.expand(hidden.shape[0], -1, -1)
        dt = 1.0 / self.steps
        for i in range(self.steps):
            t = torch.full((hidden.shape[0],), 1.0 - i * dt, device=hidden.device)
            x = x - dt * self.velocity(conditions, x, t)
        return {"actions": x.clamp(-1, 1)}


def build_action_head(name: str, chunk: int, action_dim: int, hidden_size: int, lm_head: Callable | None,
                      first_action_id: int, n_action_ids: int, flow_steps: int = DEFAULT_FLOW_STEPS,
                      flow_context: str = "slots") -> ActionHead | None:
    """The head module of ``name`` (None for the autoregressive ``tokens`` and ``fast``: the LM head decodes)."""
    check_head(name)
    if name in AUTOREGRESSIVE_HEADS:
        return None
    if name == "tokens-parallel":
        return ParallelTokenHead(chunk, action_dim, hidden_size, lm_head, first_action_id, n_action_ids)
    if name == "flow":
        return FlowMatchingHead(chunk, action_dim, hidden_size, steps=flow_steps, context=flow_context)
    return L1RegressionHead(chunk, action_dim, hidden_size)

