"""8-bit and 4-bit (bitsandbytes) loading of a released-layout checkpoint on the CPU: the model loads quantized,
acts (single and batched, fast path = ``generate``), and the server's loader reports the precision."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tiny_models import random_image

from prismatic.models.checkpoint import load_checkpoint, quantization_kwargs
from prismatic.serving import deploy
from prismatic.serving.policy import model_precision
from prismatic.vla.prompting import vla_prompt

bnb = pytest.importorskip("bitsandbytes")

IMAGES = [random_image(np.random.default_rng(seed), 96) for seed in range(2)]
PROMPTS = [vla_prompt(text) for text in ("pick up the cup", "open the drawer")]
QUANT = {"int8": {"load_in_8bit": True}, "int4": {"load_in_4bit": True}}
LAYER = {"int8": "Linear8bitLt", "int4": "Linear4bit"}


@pytest.fixture(scope="module", params=list(QUANT))
def quantized(request, tiny_vla_dir):
    model, processor = load_checkpoint(tiny_vla_dir, **QUANT[request.param])
    return request.param, model, processor


def test_loads_quantized(quantized, tiny_vla):
    name, model, _ = quantized
    layers = [m for m in model.modules() if type(m).__name__ == LAYER[name]]
    assert len(layers) > 20, "the linear layers should be quantized"
    assert type(model.get_output_embeddings()) is torch.nn.Linear, "the LM head stays unquantized"
    assert model.device.type == "cpu"
    assert model.get_memory_footprint() < tiny_vla[0].get_memory_footprint()
    assert model_precision(model) == name
    assert model.norm_stats == tiny_vla[0].norm_stats


def test_quantized_model_acts(quantized):
    name, model, processor = quantized
    stats = model.get_action_stats()
    lo, hi, mask = (np.asarray(stats[k]) for k in ("q01", "q99", "mask"))
    single = [model.predict_action(**processor(p, img)) for p, img in zip(PROMPTS, IMAGES)]
    for action in single:
        assert action.shape == (7,) and np.isfinite(action).all()
        assert np.all((action[mask] >= lo[mask] - 1e-6) & (action[mask] <= hi[mask] + 1e-6))
    batch = model.predict_action(**processor(PROMPTS, IMAGES))
    assert batch.shape == (2, 7)
    np.testing.assert_allclose(batch, np.stack(single), rtol=0, atol=1e-9)
    via_generate = model.predict_action(**processor(PROMPTS[0], IMAGES[0]), use_generate=True)
    np.testing.assert_allclose(via_generate, single[0], rtol=0, atol=1e-9)


def test_deploy_loader_quantizes(tiny_vla_dir):
    cfg = deploy.parse_config(["--openvla_path", str(tiny_vla_dir), "--load_in_4bit", "--device", "cpu",
                                 "--warmup", "false"])
    assert cfg.load_in_4bit and not cfg.load_in_8bit
    policy = deploy.load_policy(cfg)
    try:
        assert policy.metadata()["precision"] == "int4"
        assert policy.act(IMAGES[0], "pick up the cup", timeout=60).shape == (7,)
    finally:
        policy.close()
    with pytest.raises(ValueError, match="at most one"):
        deploy.load_policy(deploy.parse_config(["--openvla_path", str(tiny_vla_dir), "--load_in_8bit",
                                                "--load_in_4bit"]))


def test_quantization_kwargs(tiny_vla_dir):
    with pytest.raises(ValueError, match="at most one"):
        quantization_kwargs(tiny_vla_dir, None, "cpu", True, True)
    kwargs = quantization_kwargs(tiny_vla_dir, None, "cpu", False, True)
    assert kwargs["device_map"] == "cpu"
    skip = kwargs["quantization_config"].llm_int8_skip_modules
    assert "language_model.lm_head" in skip
    assert quantization_kwargs(tiny_vla_dir, torch.bfloat16, "cuda:1", True, False)["device_map"] == {"": "cuda:1"}
