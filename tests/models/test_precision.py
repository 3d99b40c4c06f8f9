"""w8a8: int8 linear layers with dynamically quantized inputs, on the CPU (prismatic/models/precision.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn as nn

from prismatic.models.precision import (
    W8A8,
    cpu_flags,
    cpu_int8_report,
    part_precisions,
    quantize_w8a8,
    set_precision,
)
from prismatic.vla.prompting import vla_prompt
from tiny_models import make_tiny_vla, random_image

PROMPTS = ["pick up the cup", "open the top drawer of the cabinet slowly", "push the button"]


def batch_of(processor, rng, prompts=PROMPTS):
    return processor([vla_prompt(p) for p in prompts], [random_image(rng, 64) for _ in prompts])


def float_linears(module: nn.Module) -> int:
    return sum(type(m) is nn.Linear for m in module.modules())


def test_w8a8_quantizes_every_linear_layer_and_acts_like_fp32(rng) -> None:
    model, processor = make_tiny_vla()
    batch = batch_of(processor, rng)
    want = model.predict_action(**batch)
    set_precision(model, vision=W8A8, llm=W8A8)
    assert part_precisions(model) == {"vision": W8A8, "llm": W8A8}
    assert float_linears(model.vision_backbone) == float_linears(model.projector) == 0
    assert float_linears(model.language_model) == 0  # the LM head too
    got = model.predict_action(**batch)
    assert got.shape == want.shape and np.isfinite(got).all()
    # int8 moves the tiny model's logits a little; most of its (action-favouring) argmaxes stay
    assert np.mean(np.isclose(got, want)) >= 0.8


def test_w8a8_towers_in_front_of_an_fp32_llm(rng) -> None:
    model, processor = make_tiny_vla()
    batch = batch_of(processor, rng)
    want = model.predict_action(**batch)
    set_precision(model, vision=W8A8)
    assert part_precisions(model) == {"vision": W8A8, "llm": "fp32"}
    assert model.projector_dtype == torch.float32  # no float weights left in the projector: it takes fp32
    assert np.mean(np.isclose(model.predict_action(**batch), want)) >= 0.8


def test_w8a8_continuous_head_stays_close_to_fp32() -> None:
    from prismatic.bench.heads import head_model
    from prismatic.bench.inference import make_inputs

    model = head_model("tiny-dinosiglip+tiny-llama", "l1", 4, torch.device("cpu"), 0)
    ids, pixels = make_inputs(model.config, 2, 12, 1)
    want = model.predict_action(input_ids=ids, pixel_values=pixels)
    set_precision(model, vision=W8A8, llm=W8A8)
    got = model.predict_action(input_ids=ids, pixel_values=pixels)
    assert got.shape == want.shape == (2, 4, model.config.action_dim)
    assert not np.array_equal(got, want)  # really quantized
    assert np.abs(got - want).max() < 0.1 * max(np.abs(want).max(), 1e-3)


def test_w8a8_is_one_way_and_named_errors() -> None:
    model, _ = make_tiny_vla()
    set_precision(model, llm=W8A8)
    with pytest.raises(ValueError, match="cannot be undone"):
        set_precision(model, llm="bf16")
    set_precision(model, vision="bf16")  # the other part still casts
    assert part_precisions(model) == {"vision": "bf16", "llm": W8A8}
    with pytest.raises(ValueError, match="not a bare nn.Linear"):
        quantize_w8a8(nn.Linear(4, 4))
    with pytest.raises(ValueError, match="chosen at load time"):
        set_precision(model, vision="int4")


@pytest.mark.slow
def test_compiled_w8a8_gives_the_eager_w8a8_ids(rng) -> None:
    torch._dynamo.reset()
    model, processor = make_tiny_vla()
    set_precision(model, vision=W8A8, llm=W8A8)
    batch = batch_of(processor, rng, PROMPTS[:2])
    np.testing.assert_array_equal(model.predict_action(**batch, compile=True), model.predict_action(**batch))


def test_deploy_serves_w8a8_and_reports_it(tiny_vla_dir, rng) -> None:
    from prismatic.serving import deploy

    def load(*flags: str):
        return deploy.load_policy(deploy.parse_config(["--openvla_path", str(tiny_vla_dir), "--device", "cpu",
                                                       "--warmup", "false", *flags]))

    policy = load("--dtype", "w8a8")
    assert policy.metadata()["precision"] == W8A8
    action = policy.act(random_image(rng, 64), "pick up the cup", unnorm_key="tiny_ds")
    assert action.shape == (7,) and np.isfinite(action).all()
    policy.close()
    policy = load("--vision_dtype", "w8a8")
    assert policy.metadata()["precision"] == "w8a8 vision + fp32 llm"
    policy.close()
    policy = load("--dtype", "w8a8", "--vision_dtype", "bf16")
    assert policy.metadata()["precision"] == "bf16 vision + w8a8 llm"
    policy.close()
    with pytest.raises(ValueError, match="CPU's int8 path"):
        load("--dtype", "w8a8", "--load_in_8bit")


def test_the_int8_check_names_the_units() -> None:
    fast, line = cpu_int8_report()
    assert line.startswith("int8 on this CPU: ") and fast == bool({"avx512_vnni", "avx_vnni", "amx_int8"} & cpu_flags())
