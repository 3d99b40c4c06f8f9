"""Per-rank peak host (CPU RAM) and device (GPU) memory of the scale path, by arithmetic (``scripts/bench_memory.py``).

Every number of the 7B tables is **arithmetic**: exact parameter counts of the named model built on the ``meta``
device, with the training stage applied by the trainer's own functions (``apply_stage``,
``freeze_unused_parameters``, ``training_dtypes``), times bytes per parameter of each tensor kind. Nothing of the
7B was run. :func:`check_tiny` applies the same formulas to ``tiny-dinosiglip+tiny-llama`` (and a widened variant,
whose weights stand out of a Python process's noise) and **measures** them: peak RSS deltas of rank 0's start-up in
fresh subprocesses, and the bytes of a DCP checkpoint the trainer writes.

Symbols: N all parameters (with LoRA: base + adapters), T trainable (after ``freeze_unused_parameters``: the last
ViT block, final norms and heads of both towers never run and are frozen), F = N - T frozen, A LoRA adapter
parameters (trainable), W ranks, t_max the largest tensor. B per-device batch, S LLM sequence (256 patches + about
40 text tokens), H / I / L / V the LLM's hidden, MLP width, layers and vocabulary. GB = 1e9 bytes.

Bytes per parameter, this design (``prismatic/training``):

- trainable parameters: fp32 master weights (4), sharded 1/W;
- frozen parameters: bf16 (2) under mixed precision when the start is the bf16 release (LoRA's base, the unused ViT
  blocks), fp32 (4) when the start is a fresh fp32 build (pretraining from ``base_vlm``);
- gradients: FSDP2 keeps sharded fp32 gradients (4) of trainable parameters only (reduce dtype fp32); with gradient
  accumulation it keeps *unsharded* fp32 gradients between micro-batches (+ 4 T (1 - 1/W));
- AdamW: two fp32 moments (8) per trainable parameter, plus a 4-byte step per tensor; the foreach step allocates one
  more fp32 temporary of the rank's trainable shard (4 T / W) while activations are freed;
- FSDP2 unsharded buffers during a step (``reshard_after_forward``): the root unit (embeddings, LM head, the towers'
  patch embeddings and unused blocks) stays gathered in bf16 through forward and backward (2 B/param, + 2 for its
  bf16 gradients if trainable); of the other units (one per ViT block, Llama layer, projector) the current and the
  prefetched one are gathered (2 x 2 B/param of the largest unit) and one unit's gradients exist unsharded (bf16 2 +
  fp32 reduce-scatter copy 4, trainable parameters only);
- start-up: rank 0 holds the model in the dtype it was loaded in (the shards cast what they receive: no fp32 copy of
  a bf16 checkpoint on the host; LoRA adapters are new fp32 tensors); other ranks hold a ``meta`` skeleton (0);
  ``broadcast_from_rank0`` sends one tensor at a time, so each device holds its shards plus one full tensor in
  flight. A bf16 load memory-maps the safetensors and the pages the broadcast reads stay mapped until start-up
  ends: + 2 N of page cache in rank 0's RSS (clean, reclaimable; measured on the widened tiny model by
  ``check_tiny``);
- save (DCP): every rank writes its own shards; DCP copies one tensor at a time to the host (about 10 MB ahead);
  gradients are freed before the save; disk = model shards + AdamW shards (LoRA from a release: adapters only);
- resume: the trainer runs the same start-up (rank 0 reads the starting weights again), then DCP reads each rank's
  shards in place; reading the optimizer state first creates it (AdamW moments) with zero gradients (transient);
- export: one process builds the skeleton in bf16 and DCP fills it (LoRA: the bf16 release plus fp32 adapters);
- a moving average of the weights (``--vla.ema_decay``, off by default and in the tables): one more fp32 copy of the
  trainable parameters, sharded like them, + 4 T / W on each device and + 4 T in each checkpoint; the export reads
  it into the same skeleton in place of the last weights (no second copy).

The release's design, as issue 10 describes it (not run here): every rank loads the released checkpoint as fp32 on
its CPU (``from_pretrained`` fp32, 4 N per rank, 8 ranks per node); the whole fp32 model moves to each GPU before
FSDP wraps it; all parameters fp32 (16 N / W of state while training); a save gathers a full fp32
``torch.save`` of the model (4 N) plus the full AdamW state (8 N) on rank 0; at resume every rank ``torch.load``-s
both on top of the fp32 model; LoRA keeps the frozen base in fp32; export in fp32.

Activations are **estimated separately** (bf16 compute, SDPA attention that stores no S x S matrix), bytes:

- vision towers: checkpointed here (``FSDPStrategy`` checkpoints the ViT blocks and the Llama layers): each block
  that runs keeps its bf16 input, 2 D x B x tokens, plus one block's recompute at a time; the release checkpointed
  only the Llama layers, so there every ViT block that runs keeps (22 D + 4 M) x B x tokens (D width, M MLP width; 22 D counts LayerNorm inputs / outputs, qkv, attention output,
  its reshaped copy and the LayerScale inputs; 4 M the GELU input and output);
- projector: 2 x B x patches x sum(in + out) over its linear layers;
- Llama with activation checkpointing: each layer's bf16 input, L x 2 B S H, plus one layer recomputed in the
  backward, (30 H + 12 I) B S (26 H + 8 I saved by the forward: RMSNorm's fp32 upcasts, q / k / v after RoPE,
  attention output, gate / up / SiLU / product; + 4 H + 4 I of its gradients);
- LM head and loss over all S positions: 14 B S V at the start of the backward (bf16 logits 2, kept for the
  metrics; fp32 log-softmax 4; its gradient and the logits' fp32 gradient 4 + 4);
- peak = vision + projector + checkpoints + max(loss, one layer's recompute).

Excluded: the CUDA context and allocator slack (about 0.5-2 GB a device), the Python / torch process (about 1 GB of
host RSS a rank), the tf.data pipeline (its shuffle buffer of up to 256k samples a rank), pinned host copies.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

MODEL_7B = "prism-dinosiglip-224px+7b"
TINY_MODEL = "tiny-dinosiglip+tiny-llama"
#: the 8-GPU full fine-tuning experiment (global batch 256 = 8 ranks x 32, no accumulation)
FULL_VLA = "prism-dinosiglip-224px+mx-bridge"
#: the one-GPU LoRA experiment (r=32, batch 16, from the released checkpoint)
LORA_VLA = "openvla-7b+lora-libero-spatial"
TEXT_TOKENS = 40  # BOS + prompt + "▁" + 7 action tokens + EOS, about
GB = 1e9
#: ``tiny-wide``: the tiny model with its LLM widened so that the weights (about 0.4 GB fp32) stand out of the
#: noise of a Python process's RSS
WIDE_LLM = {"hidden_size": 1024, "intermediate_size": 2816, "num_hidden_layers": 8, "num_attention_heads": 8,
            "num_key_value_heads": 8, "head_dim": 128}


# === Counting the model on meta ===
@dataclass(frozen=True)
class Tower:
    blocks_run: int  # the forward runs all but the last block
    tokens: int  # patches + prefix (class, register) tokens
    dim: int
    mlp_dim: int


@dataclass(frozen=True)
class Analysis:
    """One model under one training stage, in the trainer's dtypes, counted on ``meta``."""

    model_id: str
    stage: str
    frozen_dtype: str
    total: int
    vision: int
    projector: int
    llm: int
    embed: int
    lm_head: int
    llm_layers: int
    llm_layer: int
    unused: int
    trainable: int
    trainable_bytes: int
    trainable_tensors: int
    frozen: int
    frozen_bytes: int
    adapters: int  # LoRA parameters, trainable and frozen (0 without LoRA)
    largest_tensor: int
    largest_tensor_bytes: int  # in its training dtype
    #: bytes of the parameters a bf16 load cannot leave memory-mapped: trainable ones (upcast to fp32) and adapters
    fresh_bytes: int
    root_params: int
    root_trainable: int
    unit_params: int  # the largest FSDP unit other than the root
    unit_trainable: int
    hidden: int
    intermediate: int
    vocab: int
    num_patches: int
    towers: tuple[Tower, ...]
    projector_widths: int  # sum(in + out) over the projector's linear layers

    @property
    def base(self) -> int:
        return self.total - self.adapters

    @property
    def state_bytes(self) -> int:
        return self.trainable_bytes + self.frozen_bytes


def named_config(model_id: str) -> Any:
    """The ``OpenVLAConfig`` of a named model, ``tiny-wide`` included (no tokenizer download)."""
    from prismatic.conf.models import ModelConfig
    from prismatic.models.materialize import build_tokenizer, vla_config

    if model_id == "tiny-wide":
        config = named_config(TINY_MODEL)
        for key, value in WIDE_LLM.items():
            setattr(config.text_config, key, value)
        return config
    model_cfg = ModelConfig.named(model_id)
    from prismatic.models.backbones.llm.llama2 import get_llm_spec

    tokenizer = build_tokenizer(model_cfg) if get_llm_spec(model_cfg.llm_backbone_id).tokenizer_path else None
    return vla_config(model_cfg, tokenizer=tokenizer)


def staged_model(config: Any, stage: str, lora_rank: int, frozen_dtype: Any, device: str = "meta") -> Any:
    """The trainer's model under ``stage``: ``apply_stage``, ``freeze_unused_parameters``, ``training_dtypes``."""
    from prismatic.models.materialize import build_vla
    from prismatic.training.model_init import training_dtypes
    from prismatic.training.stages import LoRAConfig, apply_stage, freeze_unused_parameters

    model = apply_stage(build_vla(config, device=device), stage, LoRAConfig(rank=lora_rank))
    freeze_unused_parameters(model)
    training_dtypes(model, frozen_dtype)
    return model


def fsdp_units(model: Any) -> list[Any]:
    """The modules ``FSDPStrategy.shard`` wraps as their own units (the rest is the root unit)."""
    from timm.models.vision_transformer import Block
    from transformers.models.llama.modeling_llama import LlamaDecoderLayer

    from prismatic.training.fsdp import _is_projector
    from prismatic.training.stages import unused_modules

    unused = {id(m) for m in unused_modules(model)}
    return [m for m in model.modules()
            if id(m) not in unused and (isinstance(m, (Block, LlamaDecoderLayer)) or _is_projector(m))]


def analyze(model_id: str, stage: str = "full", lora_rank: int = 32, frozen_dtype: str = "bf16",
            config: Any = None) -> Analysis:
    import torch

    from prismatic.training.stages import unused_modules

    dtype = {"bf16": torch.bfloat16, "fp32": torch.float32}[frozen_dtype]
    config = config if config is not None else named_config(model_id)
    model = staged_model(config, stage, lora_rank, dtype)
    vla = model.get_base_model() if hasattr(model, "get_base_model") else model
    params = list(model.named_parameters())

    def n(module: Any) -> int:
        return sum(p.numel() for p in module.parameters())

    trainable = [p for _, p in params if p.requires_grad]
    frozen = [p for _, p in params if not p.requires_grad]
    largest = max((p for _, p in params), key=lambda p: p.numel())
    units = fsdp_units(model)
    in_unit = {id(p) for u in units for p in u.parameters()}
    unit = max(units, key=n)
    lm = vla.language_model
    towers = []
    for vit in (vla.vision_backbone.featurizer, getattr(vla.vision_backbone, "fused_featurizer", None)):
        if vit is not None:
            towers.append(Tower(len(vit.blocks) - 1, vit.patch_embed.num_patches + vit.num_prefix_tokens,
                                vit.embed_dim, vit.blocks[0].mlp.fc1.out_features))
    linears = [m for m in vla.projector.modules() if isinstance(m, torch.nn.Linear)]
    text = config.text_config
    return Analysis(
        model_id=model_id, stage=stage, frozen_dtype=frozen_dtype,
        total=sum(p.numel() for _, p in params),
        vision=n(vla.vision_backbone), projector=n(vla.projector), llm=n(lm),
        embed=n(lm.get_input_embeddings()), lm_head=n(lm.get_output_embeddings()),
        llm_layers=len(lm.model.layers), llm_layer=n(lm.model.layers[0]),
        unused=sum(n(m) for m in unused_modules(vla)),
        trainable=sum(p.numel() for p in trainable),
        trainable_bytes=sum(p.numel() * p.element_size() for p in trainable), trainable_tensors=len(trainable),
        frozen=sum(p.numel() for p in frozen), frozen_bytes=sum(p.numel() * p.element_size() for p in frozen),
        adapters=sum(p.numel() for name, p in params if "lora_" in name),
        largest_tensor=largest.numel(), largest_tensor_bytes=largest.numel() * largest.element_size(),
        fresh_bytes=sum(p.numel() * p.element_size() for name, p in params if p.requires_grad or "lora_" in name),
        root_params=sum(p.numel() for _, p in params if id(p) not in in_unit),
        root_trainable=sum(p.numel() for _, p in params if id(p) not in in_unit and p.requires_grad),
        unit_params=n(unit), unit_trainable=sum(p.numel() for p in unit.parameters() if p.requires_grad),
        hidden=text.hidden_size, intermediate=text.intermediate_size, vocab=text.vocab_size,
        num_patches=vla.num_patches, towers=tuple(towers),
        projector_widths=sum(m.in_features + m.out_features for m in linears),
    )


# === Formulas ===
@dataclass(frozen=True)
class Cell:
    bytes: float
    formula: str

    def __str__(self) -> str:
        return f"{self.bytes / GB:,.1f} ({self.formula})" if self.formula else f"{self.bytes / GB:,.1f}"


def activations(a: Analysis, batch: int, seq: int, towers_checkpointed: bool = True) -> dict[str, float]:
    """Activation bytes of one micro-batch (module docstring), by part, and their ``peak``. This design checkpoints
    the towers' blocks too (each keeps its bf16 input, one block is recomputed at a time); the release checkpointed
    only the LLM's layers."""
    per_block = [(22 * t.dim + 4 * t.mlp_dim) * batch * t.tokens for t in a.towers]
    if towers_checkpointed:
        vision = sum(t.blocks_run * 2 * t.dim * batch * t.tokens for t in a.towers) + max(per_block)
    else:
        vision = sum(t.blocks_run * b for t, b in zip(a.towers, per_block))
    projector = 2 * batch * a.num_patches * a.projector_widths
    checkpoints = a.llm_layers * 2 * batch * seq * a.hidden
    recompute = (30 * a.hidden + 12 * a.intermediate) * batch * seq
    loss = 14 * batch * seq * a.vocab
    return {"vision": vision, "projector": projector, "checkpoints": checkpoints, "recompute": recompute,
            "loss": loss, "peak": vision + projector + checkpoints + max(loss, recompute)}


def fsdp_buffers(a: Analysis) -> float:
    """Unsharded bytes FSDP2 holds during a step (module docstring)."""
    root = 2 * a.root_params + 2 * a.root_trainable
    unit = 2 * 2 * a.unit_params + 6 * a.unit_trainable
    return root + unit


def trainable_state(a: Analysis) -> float:
    """Gradients (fp32) + AdamW moments (2 x fp32) + AdamW steps, all ranks together."""
    return 4 * a.trainable + 8 * a.trainable + 4 * a.trainable_tensors


def device_step(a: Analysis, world: int, batch: int, seq: int, accumulation: int = 1) -> dict[str, float]:
    """Device bytes per rank during a training step of this design, by part, and the ``peak``."""
    act = activations(a, batch, seq)
    state = a.state_bytes / world + trainable_state(a) / world
    accumulate = 4 * a.trainable * (1 - 1 / world) if accumulation > 1 else 0.0
    backward = state + fsdp_buffers(a) + act["peak"] + accumulate
    optimizer = state + 4 * a.trainable / world + 2 * batch * seq * a.vocab + accumulate
    return {"state": state, "buffers": fsdp_buffers(a), "activations": act["peak"], "accumulation": accumulate,
            "optimizer_step": optimizer, "peak": max(backward, optimizer)}


def release_step(a: Analysis, world: int, batch: int, seq: int) -> float:
    """Device bytes per rank at the peak of a full fine-tuning step of the release's design (all fp32: 16 N / W)."""
    state = 16 * a.base / world
    backward = state + fsdp_buffers(a) + activations(a, batch, seq, towers_checkpointed=False)["peak"]
    return max(backward, state + 4 * a.base / world + 2 * batch * seq * a.vocab)


def checkpoint_bytes(a: Analysis, adapters_only: bool = False) -> float:
    """Tensor bytes of one DCP checkpoint, all ranks together (model shards + AdamW moments and steps)."""
    model = a.trainable_bytes if adapters_only else a.state_bytes
    return model + 8 * a.trainable + 4 * a.trainable_tensors


def ema_bytes(a: Analysis) -> float:
    """Bytes of a moving average of the weights, all ranks together: an fp32 shadow of every trainable parameter."""
    return 4 * a.trainable


def rank0_startup(a: Analysis, source: str) -> dict[str, float]:
    """Host bytes of rank 0's starting model, read in full (as the broadcast reads it): ``anon`` (allocated) and
    ``file`` (pages of the memory-mapped safetensors: a bf16 load keeps the frozen tensors as views of the file,
    which keeps the whole mapping, and every page the broadcast read, resident; clean page cache the kernel may
    drop under pressure, but counted in the RSS), and the ``peak`` RSS (+ one tensor being converted)."""
    if source == "fp32-build":
        anon, file = a.state_bytes, 0.0
    else:  # the bf16 release stays mapped as loaded; only LoRA adapters are new (fp32)
        anon, file = 4.0 * a.adapters, 2 * a.base
    return {"anon": anon, "file": file, "peak": anon + file + a.largest_tensor_bytes}


def _gb(v: float) -> str:
    return f"{v / GB:,.1f}"


@dataclass(frozen=True)
class Row:
    phase: str
    cells: tuple[Cell | str, ...]


def full_rows(a: Analysis, pre: Analysis, world: int, batch: int, seq: int, accumulation: int) -> list[Row]:
    """Phases of full fine-tuning (``a``: from the bf16 release) / pretraining (``pre``: fp32 build), FSDP
    full-shard on ``world`` ranks: this design (host rank 0, host other ranks, device) and the release's."""
    W, N, T = world, a.base, a.trainable
    step = device_step(a, W, batch, seq, accumulation)
    act = activations(a, batch, seq)
    rel_act = activations(a, batch, seq, towers_checkpointed=False)["peak"]
    shard_io = a.largest_tensor * 4 / W + 10e6  # one fp32 shard in DCP's host staging, 10 MB copy-ahead
    r0, r0_pre = rank0_startup(a, "release-bf16"), rank0_startup(pre, "fp32-build")
    bcast = Cell(a.state_bytes / W + 4 * a.largest_tensor, "(4T+2F)/W + 4 t_max")
    rel_state = 16 * N / W
    rel_step = release_step(a, W, batch, seq)
    zero = Cell(0, "meta")
    rows = [
        Row("start-up, fine-tuning from the bf16 release", (
            Cell(r0["peak"], f"{_gb(r0['anon'])} anon (no upcast on the host) + {_gb(r0['file'])} page "
                             f"cache 2N: the mmapped bf16 release"), zero, bcast,
            Cell(4 * N, "4N fp32 load"), Cell(4 * N, "4N: whole model on the GPU"))),
        Row("start-up, pretraining (fp32 build on rank 0)", (
            Cell(r0_pre["peak"], "4N"), zero, Cell(pre.state_bytes / W + 4 * pre.largest_tensor, "4N/W + 4 t_max"),
            Cell(4 * N, "4N"), Cell(4 * N, "4N"))),
        Row("step: sharded state (params, grads, AdamW)", (
            Cell(0, ""), Cell(0, ""), Cell(step["state"], "(16T+2F)/W"), Cell(0, ""), Cell(rel_state, "16N/W"))),
        Row("step: FSDP unsharded buffers", (
            "", "", Cell(step["buffers"], "4 P_root + 10 P_unit"), "", Cell(fsdp_buffers(a), "assumed the same"))),
        Row(f"step: activations (estimate, B={batch}, S={seq})", (
            "", "", Cell(act["peak"], "see formula"), "", Cell(rel_act, "towers not checkpointed"))),
        Row("step: backward (state + buffers + activations)", (
            "", "", Cell(step["state"] + step["buffers"] + act["peak"] + step["accumulation"], "sum"), "",
            Cell(rel_state + fsdp_buffers(a) + rel_act, "sum"))),
        Row("step: AdamW step (activations freed)", (
            "", "", Cell(step["optimizer_step"], "state + 4T/W foreach temporary + 2BSV logits"), "",
            Cell(16 * N / W + 4 * N / W + 2 * batch * seq * a.vocab, "same, all fp32"))),
        Row("**step: peak**", (
            Cell(0, "model on device"), Cell(0, ""), Cell(step["peak"], "max(backward, optimizer step)"), Cell(0, ""),
            Cell(rel_step, "max(backward, optimizer step)"))),
        Row("save", (
            Cell(shard_io, "one shard staged"), Cell(shard_io, "one shard staged"),
            Cell(a.state_bytes / W + 8 * T / W, "(12T+2F)/W, no grads"),
            Cell(4 * N + 8 * N, "4N model + 8N AdamW gathered"),
            Cell(16 * N / W + 4 * a.unit_params, "16N/W + gather"))),
        Row("resume", (
            Cell(r0["peak"] + 2 * shard_io, "start-up again + read buffers"), Cell(2 * shard_io, "read buffers"),
            Cell(a.state_bytes / W + 12 * T / W, "(16T+2F)/W"),
            Cell(4 * N + 12 * N, "4N model + torch.load 12N"),
            Cell(max(4 * N, 12 * N / W), "max(4N whole model, 12N/W params + AdamW)"))),
        Row("export (one process)", (
            Cell(2 * N + 2 * 4 * a.largest_tensor, "2N bf16 + fp32 read of t_max"), "", Cell(0, "CPU"),
            Cell(4 * N, "4N fp32"), "")),
    ]
    return rows


def lora_rows(a: Analysis, batch: int, seq: int) -> list[Row]:
    """Phases of LoRA from the bf16 release on one GPU: this design and the release's (base in fp32)."""
    N, A = a.base, a.trainable
    step = device_step(a, 1, batch, seq)
    act = activations(a, batch, seq)
    rel_act = activations(a, batch, seq, towers_checkpointed=False)["peak"]
    r0 = rank0_startup(a, "release-bf16")
    rel_state = 4 * N + 16 * A
    return [
        Row("start-up from the bf16 release", (
            Cell(r0["peak"], f"{_gb(r0['anon'])} anon 4A + {_gb(r0['file'])} page cache 2N: the mmapped release"),
            Cell(a.state_bytes + a.largest_tensor_bytes, "2N + 4A + t_max"),
            Cell(4 * N, "4N fp32 load"), Cell(4 * N + 4 * A, "4N + 4A"))),
        Row("step: state (base, adapters, grads, AdamW)", (
            Cell(0, ""), Cell(step["state"], "2N + 16A"), Cell(0, ""), Cell(rel_state, "4N + 16A"))),
        Row("step: FSDP unsharded buffers", ("", Cell(step["buffers"], "2 P_root + 4 P_unit"), "", "")),
        Row(f"step: activations (estimate, B={batch}, S={seq})", (
            "", Cell(act["peak"], "see formula"), "", Cell(rel_act, "towers not checkpointed"))),
        Row("**step: peak**", (
            Cell(0, "model on device"), Cell(step["peak"], "sum"), Cell(0, ""), Cell(rel_state + rel_act, "sum"))),
        Row("save (adapters only)", (
            Cell(a.largest_tensor_bytes, "one tensor staged"), Cell(a.state_bytes + 8 * A, "2N + 12A, no grads"),
            Cell(4 * A, "adapters"), Cell(rel_state - 4 * A, "4N + 12A"))),
        Row("resume", (
            Cell(r0["peak"], "start-up again"), Cell(a.state_bytes + 12 * A, "2N + 16A"),
            Cell(4 * N + 12 * A, "4N + torch.load"), Cell(4 * N + 4 * A, "4N + 4A"))),
        Row("export (merge, one process)", (
            Cell(2 * N + 4 * a.adapters, "2N bf16 + 4A fp32"), Cell(0, "CPU"), Cell(4 * N, "4N fp32"), "")),
    ]


def markdown(header: Sequence[str], rows: Sequence[Row]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join([r.phase, *(str(c) for c in r.cells)]) + " |" for r in rows]
    return "\n".join(lines)


FULL_HEADER = ("phase", "this design: host, rank 0", "host, other ranks", "device, per rank",
               "release (issue 10): host, per rank", "release: device, per rank")
LORA_HEADER = ("phase", "this design: host", "device", "release (issue 10): host", "release: device")


def counts_table(model_id: str, lora_rank: int) -> tuple[str, Analysis, Analysis]:
    """Parameter counts of ``model_id`` on meta, and trainable counts of every stage."""
    from prismatic.training.stages import STAGES

    full = analyze(model_id, "full")
    lines = [f"Parameters of `{model_id}` (built on meta): total {full.total:,}; vision {full.vision:,}; "
             f"projector {full.projector:,}; LLM {full.llm:,} (token embeddings {full.embed:,}, LM head "
             f"{full.lm_head:,}, {full.llm_layers} layers of {full.llm_layer:,}); never run (last ViT block, final "
             f"norms, heads; frozen) {full.unused:,}. FSDP root unit {full.root_params:,}, largest other unit "
             f"{full.unit_params:,}; largest tensor {full.largest_tensor:,}.", "",
             "| stage | trainable | frozen | parameter bytes in training dtypes (GB) |", "|---|---|---|---|"]
    lora = None
    for stage in STAGES:
        a = full if stage == "full" else analyze(model_id, stage, lora_rank)
        if stage == "lora":
            lora = a
        name = f"lora r={lora_rank} (adapters {a.adapters:,})" if stage == "lora" else stage
        lines.append(f"| {name} | {a.trainable:,} | {a.frozen:,} | {a.state_bytes / GB:,.2f} |")
    assert lora is not None
    return "\n".join(lines), full, lora


def world_table(a: Analysis, worlds: Sequence[int], batch: int, seq: int) -> str:
    lines = ["| ranks W | device state (16T+2F)/W | device step peak (with activations) | release: device step "
             "peak | + gradient accumulation (unsharded fp32 grads) | DCP checkpoint per rank | release: host "
             "per node (8 ranks) at start-up / at resume |", "|---|---|---|---|---|---|---|"]
    for w in worlds:
        step = device_step(a, w, batch, seq)
        rel = release_step(a, w, batch, seq)
        lines.append(f"| {w} | {step['state'] / GB:,.1f} | {step['peak'] / GB:,.1f} | {rel / GB:,.1f} | "
                     f"+{4 * a.trainable * (1 - 1 / w) / GB:,.1f} | {checkpoint_bytes(a) / w / GB:,.1f} | "
                     f"{min(w, 8) * 4 * a.base / GB:,.0f} / {min(w, 8) * 16 * a.base / GB:,.0f} |")
    return "\n".join(lines)


def activation_line(a: Analysis, batch: int, seq: int) -> str:
    act = activations(a, batch, seq)
    return (f"Activations at B={batch}, S={seq}: vision {act['vision'] / GB:.1f} GB, projector "
            f"{act['projector'] / GB:.1f}, Llama checkpoints {act['checkpoints'] / GB:.1f}, one layer's recompute "
            f"{act['recompute'] / GB:.1f}, LM head + loss {act['loss'] / GB:.1f}; peak {act['peak'] / GB:.1f} GB.")


def report(model_id: str = MODEL_7B, world: int = 8, worlds: Sequence[int] = (1, 8, 64), lora_rank: int = 32,
           full_batch: int | None = None, lora_batch: int | None = None, text_tokens: int = TEXT_TOKENS) -> str:
    """The whole Markdown report of the arithmetic (no measurement)."""
    from prismatic.conf.vla import VLAConfig

    full_vla, lora_vla = VLAConfig.named(FULL_VLA), VLAConfig.named(LORA_VLA)
    full_batch = full_batch or full_vla.per_device_batch_size
    lora_batch = lora_batch or lora_vla.per_device_batch_size
    accumulation = max(1, full_vla.global_batch_size // (full_batch * world))
    counts, full, lora = counts_table(model_id, lora_rank)
    pre = analyze(model_id, "full", frozen_dtype="fp32")
    seq = full.num_patches + text_tokens
    out = [counts, "",
           f"### Full fine-tuning / pretraining, FSDP full-shard, {world} ranks, batch {full_batch} per rank "
           f"(`{FULL_VLA}`, gradient accumulation {accumulation}); GB per rank", "",
           markdown(FULL_HEADER, full_rows(full, pre, world, full_batch, seq, accumulation)), "",
           activation_line(full, full_batch, seq), "",
           f"Checkpoint on disk: this design {checkpoint_bytes(full) / GB:,.1f} GB in all ((12T+2F): model shards "
           f"+ AdamW), {checkpoint_bytes(full) / world / GB:,.1f} GB written and read by each rank; the release "
           f"(issue 10): {4 * full.base / GB:,.1f} GB model + {8 * full.base / GB:,.1f} GB AdamW, written by rank 0 "
           f"and read by every rank. A moving average of the weights (`--vla.ema_decay`) adds "
           f"{ema_bytes(full) / world / GB:,.1f} GB per rank on the device (4T/W) and {ema_bytes(full) / GB:,.1f} GB "
           f"to the checkpoint (4T).", "",
           f"### LoRA r={lora_rank} from the bf16 release, 1 GPU, batch {lora_batch} (`{LORA_VLA}`); GB", "",
           markdown(LORA_HEADER, lora_rows(lora, lora_batch, seq)), "",
           activation_line(lora, lora_batch, seq), "",
           f"Checkpoint on disk: {checkpoint_bytes(lora, adapters_only=True) / GB:,.2f} GB (12A: adapters + their "
           f"AdamW; the frozen base is re-read from the release). Export: a {2 * lora.base / GB:,.1f} GB bf16 model "
           f"(the release's design: {4 * lora.base / GB:,.1f} GB in fp32).", "",
           f"### Full fine-tuning by number of ranks (batch {full_batch} per rank, no accumulation unless noted); GB",
           "", world_table(full, worlds, full_batch, seq)]
    return "\n".join(out)
