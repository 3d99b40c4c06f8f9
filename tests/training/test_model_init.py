"""Start-up of a run: rank 0's real weights scattered into shards of a ``meta`` skeleton, with pretrained
component weights, training dtypes, the attention kernel and the QLoRA checks (a world of one here; the
two-rank path runs in test_train_distributed.py and test_accumulation.py)."""

from __future__ import annotations

import dataclasses

import pytest
import safetensors.torch
import torch
from torch.distributed.checkpoint.state_dict import StateDictOptions, get_model_state_dict

from models.test_pretrained import make_model, timm_vit, tiny_llama_dir, write_prismatic
from prismatic.conf.models import ModelConfig
from prismatic.conf.vla import VLAConfig
from prismatic.models.materialize import build_tokenizer
from prismatic.training import distributed
from prismatic.training.fsdp import FSDPStrategy
from prismatic.training.model_init import build_quantized_model, build_sharded_model, check_attention

TINY = "tiny+mx-tiny-bridge"


def start(vla: VLAConfig, pretrained: dict | None = None, checkpoint=None):
    ctx = distributed.init_distributed()
    strategy = FSDPStrategy(vla.train_strategy, vla.enable_mixed_precision_training, True, False)
    model, processor, _ = build_sharded_model(vla, checkpoint, None, lambda m: strategy.shard(m, ctx.device, 1),
                                              ctx.device, True, pretrained)
    return model


def full_state(model) -> dict[str, torch.Tensor]:
    return get_model_state_dict(model, options=StateDictOptions(full_state_dict=True, cpu_offload=True))


@pytest.fixture(scope="module")
def reference():
    return make_model(build_tokenizer(ModelConfig.named("tiny-dinosiglip+tiny-llama")))


def test_pretrained_towers_and_llama_are_bit_equal_after_start_up(tmp_path, reference) -> None:
    towers = []
    for i, name in enumerate(("dino", "siglip")):
        vit = timm_vit(reference, i, seed=10 + i)
        safetensors.torch.save_file(vit.state_dict(), tmp_path / f"{name}.safetensors")
        towers.append((tmp_path / f"{name}.safetensors", vit.state_dict()))
    llm_dir, llm_state = tiny_llama_dir(reference, tmp_path / "llama")
    vla = dataclasses.replace(VLAConfig.named(TINY), vision_weights=[str(p) for p, _ in towers],
                              llm_weights=str(llm_dir))
    state = full_state(start(vla, {"vision_weights": vla.vision_weights, "llm_weights": vla.llm_weights}))
    for prefix, (_, written) in zip(("vision_backbone.featurizer.", "vision_backbone.fused_featurizer."), towers):
        for key, value in written.items():
            assert torch.equal(state[prefix + key.replace(".gamma", ".scale_factor")], value), key
    for key, value in llm_state.items():
        ours = state["language_model." + key]
        if key.endswith(("embed_tokens.weight", "lm_head.weight")):
            assert torch.equal(ours[: value.shape[0]], value), key
        else:
            assert torch.equal(ours, value), key
    # The RoPE frequencies (not in any state dict) were recomputed, not left as to_empty garbage.
    model_rope = dict(start(VLAConfig.named(TINY)).named_buffers())
    ref_rope = dict(reference.named_buffers())
    for name in ("language_model.model.rotary_emb.inv_freq", "language_model.model.rotary_emb.original_inv_freq"):
        assert torch.equal(model_rope[name], ref_rope[name])


def test_prismatic_vlm_checkpoint_is_bit_equal_after_start_up(tmp_path, reference) -> None:
    source = make_model(build_tokenizer(ModelConfig.named("tiny-dinosiglip+tiny-llama")), seed=5)
    with torch.no_grad():
        for p in source.parameters():
            p.add_(0.1)
    vlm = write_prismatic(tmp_path / "vlm", source)
    state = full_state(start(VLAConfig.named(TINY), {"pretrained_vlm": vlm}))
    expected = source.state_dict()
    for key, value in state.items():
        if key.startswith(("projector.", "language_model.", "vision_backbone.")):
            assert torch.equal(value, expected[key]), key


def test_lora_keeps_its_frozen_base_in_the_load_dtype_and_adapters_in_fp32(tiny_vla_dir) -> None:
    vla = dataclasses.replace(VLAConfig.named("tiny+lora-tiny-bridge"), enable_mixed_precision_training=True,
                              load_dtype="bf16")
    model = start(vla, checkpoint=tiny_vla_dir)
    dtypes = {(p.requires_grad, p.dtype) for p in model.parameters()}
    assert dtypes == {(True, torch.float32), (False, torch.bfloat16)}
    # Without mixed precision everything stays fp32 (FSDP2 needs one dtype per unit then).
    fp32 = start(dataclasses.replace(vla, enable_mixed_precision_training=False), checkpoint=tiny_vla_dir)
    assert {p.dtype for p in fp32.parameters()} == {torch.float32}


def test_attention_kernel_reaches_the_llm_and_flash_needs_its_package() -> None:
    model = start(dataclasses.replace(VLAConfig.named(TINY), attn_implementation="eager"))
    assert model.language_model.config._attn_implementation == "eager"
    with pytest.raises(ValueError, match="unknown attn_implementation"):
        check_attention("flash")
    import importlib.util

    if importlib.util.find_spec("flash_attn") is None:
        with pytest.raises(ValueError, match="needs the flash-attn package"):
            check_attention("flash_attention_2")


def test_qlora_errors_name_the_fix(tiny_vla_dir) -> None:
    vla = dataclasses.replace(VLAConfig.named("tiny+lora-tiny-bridge"), quantize_4bit=True)
    with pytest.raises(ValueError, match="needs a CUDA GPU"):
        build_quantized_model(vla, tiny_vla_dir, 1, torch.device("cpu"))
    with pytest.raises(ValueError, match="pass --pretrained_checkpoint"):
        build_quantized_model(vla, None, 1, torch.device("cuda", 0))
    with pytest.raises(ValueError, match="runs on one GPU"):
        build_quantized_model(vla, tiny_vla_dir, 2, torch.device("cuda", 0))


def test_qlora_keeps_the_experiments_head_views_state_and_attention(tiny_vla_dir) -> None:
    """The 4-bit base gets the run's l1 head, two views and a state input (random, unquantized, trained in full)
    and its attention kernel; a training step reaches the adapters and the head (bitsandbytes' CPU backend)."""
    import bitsandbytes as bnb

    from prismatic.training.model_init import quantized_lora_model

    vla = dataclasses.replace(VLAConfig.named("tiny+lora-tiny-bridge"), quantize_4bit=True, action_head="l1",
                              action_chunk=2, camera_views=("primary", "wrist"), proprio_dim=5,
                              attn_implementation="eager")
    model, processor = quantized_lora_model(vla, tiny_vla_dir, torch.device("cpu"))
    base = model.get_base_model()
    config = base.config
    assert (config.action_head, config.action_chunk, config.num_images_in_input, config.proprio_dim) == ("l1", 2, 2, 5)
    assert processor.image_processor.num_images_in_input == 2
    assert base.language_model.config._attn_implementation == "eager"
    assert any(isinstance(m, bnb.nn.Linear4bit) for m in base.language_model.modules())
    assert not any(isinstance(m, bnb.nn.Linear4bit) for m in base.action_head.modules())
    assert not any(isinstance(m, bnb.nn.Linear4bit) for m in base.proprio_projector.modules())
    trainable = {n: p for n, p in model.named_parameters() if p.requires_grad}
    assert any("lora_A" in n for n in trainable) and {p.dtype for p in trainable.values()} == {torch.float32}
    assert any("action_head" in n for n in trainable) and any("proprio_projector" in n for n in trainable)

    ids = torch.tensor([[1, 5, 6, 7] + [processor.tokenizer.pad_token_id] * 14])
    labels = ids.clone()
    labels[:, :4] = -100
    size = config.image_sizes[0]
    out = model(input_ids=ids, attention_mask=torch.ones_like(ids), pixel_values=torch.randn(1, 12, size, size),
                labels=labels, actions=torch.rand(1, 14) * 2 - 1, proprio=torch.randn(1, 5))
    out.loss.backward()
    grads = {n for n, p in trainable.items() if p.grad is not None and p.grad.abs().sum() > 0}
    assert any("lora_B" in n for n in grads) and any("action_head" in n for n in grads)



def test_a_bf16_checkpoint_becomes_fp32_master_weights_equal_to_it(tiny_vla_dir, tmp_path) -> None:
    """Rank 0 keeps the checkpoint in bf16 (its stored dtype); the fp32 shards receive exactly its values."""
    from prismatic.models.checkpoint import load_checkpoint, save_checkpoint

    bf16, processor = load_checkpoint(tiny_vla_dir, dtype=torch.bfloat16)
    save_checkpoint(bf16, processor, tmp_path / "bf16")
    model = start(VLAConfig.named(TINY), checkpoint=tmp_path / "bf16")
    assert {p.dtype for p in model.parameters()} == {torch.float32}
    state, expected = full_state(model), bf16.state_dict()
    assert state.keys() == expected.keys()
    for key, value in expected.items():
        assert torch.equal(state[key], value.float()), key
