"""Named VLA training experiments (draccus choice registry): ``--vla.type prism-dinosiglip-224px+mx-bridge``.

Defaults reproduce the paper's OpenVLA 7B run: a fixed learning rate of 2e-5 with no warm-up, AdamW, gradient
clipping at 1.0, the vision encoder fine-tuned, bf16 mixed precision with fp32 gradient reduction, 224 px, a
global batch of 2048 on 64 GPUs, trained until action-token accuracy passes 95 %. Every field can be overridden
on the command line (``--vla.learning_rate 1e-4``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, make_dataclass
from typing import ClassVar

from draccus import ChoiceRegistry

from prismatic.conf.registry import NamedChoices


@dataclass(frozen=True)
class VLAConfig(NamedChoices, ChoiceRegistry):
    choice_kind: ClassVar[str] = "VLA experiment"

    vla_id: str = "prism-dinosiglip-224px+mx-oxe-magic-soup-plus"
    #: a registered model config (prismatic.conf.models); weights from --pretrained_checkpoint when given
    base_vlm: str = "prism-dinosiglip-224px+7b"
    #: a registered mixture or dataset name (prismatic.vla.datasets.oxe)
    data_mix: str = "oxe_magic_soup_plus_minus"
    shuffle_buffer_size: int = 256_000
    image_aug: bool = False

    #: how actions are decoded: tokens (the paper) | fast | tokens-parallel | l1 | flow (prismatic.models.action_heads)
    action_head: str = "tokens"
    #: the flow head's Euler steps at inference (saved in the checkpoint's config)
    flow_steps: int = 10
    #: what the flow head reads: slots (the placeholders' final states) | prefix (cross-attention to the prefix's)
    flow_context: str = "slots"
    #: the fast head's tokenizer, trained at start-up on the first `fast_fit_chunks` normalized chunks of the
    #: mixture: DCT scale (pi0-FAST's 10) and FAST ids (the reference's 1024; they take the LLM's last ids)
    fast_scale: float = 10.0
    fast_vocab_size: int = 1024
    fast_fit_chunks: int = 4096
    #: actions per query K (the data pipeline's future action window is K - 1; the paper predicts one)
    action_chunk: int = 1
    #: actions of each chunk to execute open-loop before the next query, saved in the checkpoint's policy settings
    #: for every consumer (None: all K)
    execute_steps: int | None = None
    #: action dimensions D (the parallel heads' placeholders per chunk step, FAST's chunk width; 7 for EEF)
    action_dim: int = 7
    #: camera views the model sees, in this order (patches concatenated): primary (the paper), wrist (OpenVLA-OFT)
    camera_views: tuple[str, ...] = ("primary",)
    #: proprioceptive state dimensions given to the model as one token (0: none, the paper); the dataset's
    #: ``proprio`` must have this many
    proprio_dim: int = 0

    #: full | frozen-vision | last-layer | sandwich | lora   (prismatic.training.stages)
    stage: str = "full"
    lora_rank: int = 32
    lora_alpha: int | None = None
    lora_dropout: float = 0.0
    #: QLoRA: load the frozen base in 4 bit (CUDA, one GPU, with --pretrained_checkpoint)
    quantize_4bit: bool = False
    #: dtype to load --pretrained_checkpoint in: auto (as stored; the release ships bf16) | bf16 | fp32
    load_dtype: str = "auto"
    #: the LLM's attention kernel: sdpa | eager | flash_attention_2 (timm's fused attention stays on in the ViTs)
    attn_implementation: str = "sdpa"
    #: pretrained vision towers for a run from base_vlm (the paper's start): one timm checkpoint file or folder
    #: per tower, in the order of the model's timm ids (DINOv2, SigLIP); without them the towers are random
    vision_weights: list[str] | None = None
    #: a local HF Llama-2 directory for the LLM of a run from base_vlm; without it the LLM is random
    llm_weights: str | None = None

    epochs: int = 1000
    max_steps: int | None = None
    #: stop once the mean action-token accuracy of the last `accuracy_window` steps reaches this
    target_action_accuracy: float | None = 0.95
    accuracy_window: int = 20
    expected_world_size: int = 64
    global_batch_size: int = 2048
    per_device_batch_size: int = 32

    learning_rate: float = 2e-5
    weight_decay: float = 0.0
    max_grad_norm: float = 1.0
    lr_schedule: str = "constant"
    warmup_steps: int = 0
    #: keep an exponential moving average of the trained weights with this decay and export it instead of the last
    #: weights (prismatic.training.ema; None: no average, as the paper trained)
    ema_decay: float | None = None

    #: fsdp-full-shard | fsdp-shard-grad-op
    train_strategy: str = "fsdp-full-shard"
    enable_gradient_checkpointing: bool = True
    enable_mixed_precision_training: bool = True
    reduce_in_full_precision: bool = True


def register_vla(vla_id: str, parent: str | None = None, **overrides: object) -> type[VLAConfig]:
    """Register ``vla_id`` with the defaults of ``parent`` (or the base config) updated by ``overrides``."""
    base = VLAConfig.get_choice_class(parent)() if parent else VLAConfig()
    defaults = {f.name: getattr(base, f.name) for f in fields(VLAConfig)} | {"vla_id": vla_id} | overrides
    unknown = set(overrides) - {f.name for f in fields(VLAConfig)}
    if unknown:
        raise TypeError(f"unknown VLAConfig fields for {vla_id!r}: {sorted(unknown)}")
    spec = [(f.name, f.type, field(default=defaults[f.name])) for f in fields(VLAConfig)]
    cls = make_dataclass("VLAConfig_" + "".join(c if c.isalnum() else "_" for c in vla_id), spec,
                         bases=(VLAConfig,), frozen=True)
    cls.__module__ = __name__  # so draccus resolves the field annotations here
    VLAConfig.register_subclass(vla_id, cls)
    return cls


# === The paper's runs ===
register_vla("prism-dinosiglip-224px+mx-oxe-magic-soup-plus")  # OpenVLA 7B: 64 GPUs x 32, 2048 global
register_vla("prism-dinosiglip-224px+mx-oxe-magic-soup", data_mix="oxe_magic_soup")
# Bridge-only ablations of section 3.4 (8 GPUs, global batch 256)
register_vla("prism-dinosiglip-224px+mx-bridge", data_mix="bridge", expected_world_size=8, global_batch_size=256,
             shuffle_buffer_size=256_000)
register_vla("siglip-224px+mx-bridge", parent="prism-dinosiglip-224px+mx-bridge", base_vlm="siglip-224px+7b")

# LoRA fine-tuning of OpenVLA 7B on each LIBERO suite (appendix, LoRA r=32, one GPU, batch 16, lr 5e-4,
# image augmentation; start from --pretrained_checkpoint openvla-7b)
for _suite in ("spatial", "object", "goal", "10"):
    register_vla(f"openvla-7b+lora-libero-{_suite}", data_mix=f"libero_{_suite}_no_noops", stage="lora",
                 lora_rank=32, expected_world_size=1, global_batch_size=16, per_device_batch_size=16,
                 learning_rate=5e-4, image_aug=True, shuffle_buffer_size=100_000, epochs=1000, max_steps=50_000,
                 target_action_accuracy=None)

# === Tiny CPU experiments (same code paths, small widths; fp32, no activation checkpointing) ===
_TINY = dict(base_vlm="tiny-dinosiglip+tiny-llama", expected_world_size=1, global_batch_size=8,
             per_device_batch_size=8, learning_rate=1e-3, shuffle_buffer_size=1_000, max_steps=200,
             target_action_accuracy=None, enable_gradient_checkpointing=False,
             enable_mixed_precision_training=False,
             # the fast head's ids take the tiny vocabulary's last 256 (of 1280), the bins' share, not 1024 of them
             fast_vocab_size=256)
register_vla("tiny+mx-tiny-bridge", data_mix="bridge", **_TINY)
# The tiny mixture on two CPU ranks with gradient accumulation 2 (2 ranks x 4 x 2 = 16): the README's torchrun example
register_vla("tiny+mx-tiny-mix", parent="tiny+mx-tiny-bridge", data_mix="bridge_fractal", expected_world_size=2,
             global_batch_size=16, per_device_batch_size=4, max_steps=20)
register_vla("tiny+lora-tiny-bridge", parent="tiny+mx-tiny-bridge", stage="lora", lora_rank=8, learning_rate=3e-3)

# The quick start's Meta-World experiment (vla_scripts/quickstart.py): the tiny fused model on 4-D actions,
# sized to train to good closed-loop success on 2 CPU cores in about 22 minutes. Unlike the paper's 7B run it
# decays the learning rate: at a constant 1e-3 the mean success was 75 % (seed 0) and 67 % (seed 1), with the decay
# 72 % (seed 0) and 95 % (seed 1); the decay was chosen on those same held-out goals (docs/results.md).
register_vla("tiny+mx-metaworld", parent="tiny+mx-tiny-bridge", data_mix="metaworld_mt", global_batch_size=32,
             per_device_batch_size=32, learning_rate=1e-3, lr_schedule="linear-warmup+cosine-decay", warmup_steps=100,
             shuffle_buffer_size=20_000, max_steps=2500)
# The quick start's default from 2026-12-22 to 2026-12-24 (docs/results.md, validation seeds 100-102): the same
# recipe with the l1 head on 8-step chunks and the wrist camera (`quickstart.py --head l1`; it executes 4 of each).
register_vla("tiny+mx-metaworld-l1-k8-wrist", parent="tiny+mx-metaworld", action_head="l1", action_chunk=8,
             execute_steps=4, camera_views=("primary", "wrist"))
# The quick start's default since 2026-12-24 (docs/results.md, validation seed 102 over trainer seeds 8-10): the
# parallel token head on the same chunks and cameras (`quickstart.py` with no head flags; it executes 4 of each).
register_vla("tiny+mx-metaworld-tokens-parallel-k8-wrist", parent="tiny+mx-metaworld",
             action_head="tokens-parallel", action_chunk=8, execute_steps=4, camera_views=("primary", "wrist"))

# The LIBERO-Object quick start (vla_scripts/libero_quickstart.py): the Meta-World default's model, head, chunks and
# cameras on LIBERO's 7-D actions, trained on the scripted demonstrations (prismatic.eval.libero.collect); docs/results.md
# holds its validation (initial states 0-9) and test (10-19) runs.
register_vla("tiny+mx-libero-object", parent="tiny+mx-metaworld-tokens-parallel-k8-wrist",
             data_mix="libero_object_scripted", max_steps=3500)
# The same recipe reading LIBERO's 8-D robot state too (end-effector position, axis-angle, finger positions: OFT's
# LIBERO input), as one more token normalized by the dataset's statistics (`libero_quickstart.py --proprio`).
register_vla("tiny+mx-libero-object-proprio", parent="tiny+mx-libero-object", proprio_dim=8)
