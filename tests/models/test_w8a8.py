"""The w8a8 layers themselves (prismatic/models/w8a8.py): CPU only, bf16 attention in the towers, copies that own
their weights, and a custom op that torch.compile traces through."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
import torch.nn as nn

from prismatic.models.precision import W8A8, quantize_w8a8, set_precision
from prismatic.vla.prompting import vla_prompt
from tiny_models import make_tiny_vla, random_image


def test_w8a8_refuses_weights_off_the_cpu() -> None:
    device = "cuda" if torch.cuda.is_available() else "meta"
    with pytest.raises(ValueError, match="CPU only"):
        quantize_w8a8(nn.Sequential(nn.Linear(4, 4, device=device)))


def test_w8a8_towers_attend_in_bf16_when_asked_and_stay_close_to_fp32() -> None:
    from timm.layers import Attention

    from prismatic.models.w8a8 import W8A8Linear

    model, _ = make_tiny_vla()
    pixels = torch.randn(2, 6, *model.config.image_sizes[:1] * 2)
    with torch.inference_mode():
        want = model.vision_backbone(pixels)
        blocks = [m for m in model.vision_backbone.modules() if isinstance(m, Attention)]
        fused = copy.deepcopy(model.vision_backbone)
        quantize_w8a8(fused, attention="fp32")
        quantize_w8a8(model.vision_backbone, attention="bf16")
        assert all(not b.fused_attn and b.qkv.out_dtype == torch.bfloat16 for b in blocks)
        assert all(isinstance(b.proj, W8A8Linear) and b.proj.out_dtype == torch.float32 for b in blocks)
        assert all(m.fused_attn for m in fused.modules() if isinstance(m, Attention))
        got, got_fused = model.vision_backbone(pixels), fused(pixels)
    assert got.dtype == want.dtype == torch.float32 and not torch.equal(got, got_fused)
    scale = want.abs().max()
    assert (got - want).abs().max() < 0.1 * scale and (got_fused - want).abs().max() < 0.1 * scale
    with pytest.raises(ValueError, match="attention precision"):
        quantize_w8a8(nn.Sequential(nn.Linear(4, 4)), attention="fp16")


def test_a_copied_w8a8_model_owns_its_int8_weights() -> None:
    from prismatic.models.w8a8 import W8A8Linear

    layer = quantize_w8a8(nn.Sequential(nn.Linear(8, 4)))[0]
    twin = copy.deepcopy(layer)
    assert isinstance(twin, W8A8Linear) and twin.key != layer.key and twin.quantized is not layer.quantized
    x = torch.randn(3, 8)
    torch.testing.assert_close(twin(x), layer(x))
    out = torch.ops.prismatic.w8a8_linear(x, twin.key, twin.out_features)  # the op compiled graphs call
    torch.testing.assert_close(out, twin(x))


def test_torch_compile_traces_through_w8a8_layers() -> None:
    """dynamo used to capture nothing around torch's quantized layers; the custom op keeps one graph."""
    torch._dynamo.reset()
    model, _ = make_tiny_vla()
    set_precision(model, vision=W8A8)
    pixels = torch.randn(1, 6, *model.config.image_sizes[:1] * 2)
    with torch.inference_mode():
        explained = torch._dynamo.explain(model.vision_backbone)(pixels)
    assert explained.graph_count == 1 and explained.graph_break_count == 0
    assert explained.op_count > 0


def test_the_llm_attends_in_bf16_through_a_registered_attention_function(rng) -> None:
    from prismatic.models.w8a8 import BF16_ATTENTION

    model, processor = make_tiny_vla()
    prompts = ["pick up the cup", "open the top drawer of the cabinet slowly", "push the button"]
    batch = processor([vla_prompt(p) for p in prompts], [random_image(rng, 64) for _ in prompts])
    want = model.predict_action(**batch)
    fp32_attention = copy.deepcopy(model)
    quantize_w8a8(fp32_attention.language_model, attention="fp32")
    assert fp32_attention.language_model.config._attn_implementation == "sdpa"
    quantize_w8a8(model.language_model, attention="bf16")
    assert model.language_model.config._attn_implementation == BF16_ATTENTION
    got = model.predict_action(**batch)
    assert got.shape == want.shape and np.mean(np.isclose(got, want)) >= 0.8
    assert np.mean(np.isclose(got, fp32_attention.predict_action(**batch))) >= 0.8

