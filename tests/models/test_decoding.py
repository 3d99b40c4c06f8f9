"""Decoding: the compiled decoder gives the eager ids in fp32, compiles once per batch size (no recompilation for
other prompts or steps, checked by dynamo itself), and a compiled policy compiles everything in its warm-up; mixed
precision (bf16 towers, fp32 LLM) runs and agrees with fp32."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from prismatic.models.decoding import align_prompts
from prismatic.models.precision import cpu_bf16_report, part_precisions, set_precision
from prismatic.vla.prompting import vla_prompt
from tiny_models import make_tiny_vla, random_image

PROMPTS = ["pick up the cup", "open the top drawer of the cabinet slowly", "push the button"]


def inputs(processor, rng, prompts):
    return processor([vla_prompt(p) for p in prompts], [random_image(rng, 64) for _ in prompts])


def unique_graphs() -> int:
    from torch._dynamo.utils import counters

    return counters["stats"]["unique_graphs"]


def test_align_prompts_left_pads_and_appends_the_space_token() -> None:
    ids = torch.tensor([[1, 5, 6, 0], [1, 7, 9, 29871]])
    mask = torch.tensor([[1, 1, 1, 0], [1, 1, 1, 1]])
    out, out_mask = align_prompts(ids, mask, space_id=29871, pad_id=0)
    assert out.tolist() == [[1, 5, 6, 29871], [1, 7, 9, 29871]] and out_mask.all()
    out, out_mask = align_prompts(ids[:1, :2], None, space_id=29871, pad_id=0)
    assert out.tolist() == [[1, 5, 29871]]


@pytest.mark.slow
def test_compiled_decoding_equals_eager_and_never_recompiles(rng) -> None:
    torch._dynamo.reset()
    model, processor = make_tiny_vla()
    for batch in (1, 2):
        first = inputs(processor, rng, PROMPTS[:batch])
        np.testing.assert_array_equal(model.predict_action(**first, compile=True), model.predict_action(**first))
    graphs = unique_graphs()
    with torch._dynamo.config.patch(error_on_recompile=True):  # any recompilation raises
        for batch in (1, 2):
            for start in range(len(PROMPTS) - batch + 1):  # other prompt lengths, same batch size
                other = inputs(processor, rng, PROMPTS[start:start + batch])
                np.testing.assert_array_equal(model.predict_action(**other, compile=True),
                                              model.predict_action(**other))
    assert unique_graphs() == graphs
    too_long = processor(vla_prompt("word " * 200), random_image(rng, 64))
    with pytest.raises(ValueError, match="max_prompt_tokens"):
        model.predict_action(**too_long, compile=True)


@pytest.mark.slow
def test_a_compiled_policy_compiles_in_its_warm_up(rng) -> None:
    from prismatic.serving.policy import Policy

    torch._dynamo.reset()
    model, processor = make_tiny_vla()
    policy = Policy(model, processor, max_batch_size=3, compile=True)
    assert policy.batch_buckets == [1, 2, 3] and policy.metadata()["compiled"]
    policy.warmup()
    graphs = unique_graphs()
    with torch._dynamo.config.patch(error_on_recompile=True):
        frames = [random_image(rng, 64) for _ in range(3)]
        assert policy.act(frames[0], "pick up the cup").shape == (7,)
        assert policy.predict(frames[:2], ["a", "b"]).shape == (2, 7)
        assert policy.predict(frames, ["a", "b", "c"]).shape == (3, 7)
    assert unique_graphs() == graphs
    eager = Policy(model, processor)
    np.testing.assert_array_equal(policy.predict(frames, PROMPTS), eager.predict(frames, PROMPTS))
    policy.close()


def test_bf16_towers_in_front_of_an_fp32_llm(rng) -> None:
    model, processor = make_tiny_vla()
    batch = inputs(processor, rng, PROMPTS)
    want = model.predict_action(**batch)
    set_precision(model, vision="bf16")
    assert part_precisions(model) == {"vision": "bf16", "llm": "fp32"}
    assert model.vision_dtype == torch.bfloat16
    mixed = model.predict_action(**batch)
    assert mixed.shape == want.shape and np.isfinite(mixed).all()
    # the tiny model's LM head favours action tokens strongly, so bf16 patches rarely flip a token
    assert np.mean(np.isclose(mixed, want)) >= 0.8
    set_precision(model, vision="fp32", llm="bf16")
    assert part_precisions(model) == {"vision": "fp32", "llm": "bf16"}
    assert np.isfinite(model.predict_action(**batch)).all()
    with pytest.raises(ValueError, match="chosen at load time"):
        set_precision(model, llm="int8")


def test_the_bf16_check_names_the_units() -> None:
    fast, line = cpu_bf16_report()
    assert line.startswith("bf16 on this CPU: ") and (("fast" in line) == fast)


def test_deploy_sets_the_vision_precision_and_reports_it(tiny_vla_dir) -> None:
    from prismatic.serving import deploy

    policy = deploy.load_policy(deploy.parse_config(["--openvla_path", str(tiny_vla_dir), "--vision_dtype", "bf16",
                                                     "--device", "cpu", "--warmup", "false"]))
    meta = policy.metadata()
    assert meta["precision"] == "bf16 vision + fp32 llm" and meta["compiled"] is False
    with pytest.raises(ValueError, match="vision_dtype applies to unquantized"):
        deploy.load_policy(deploy.parse_config(["--openvla_path", str(tiny_vla_dir), "--load_in_8bit",
                                                "--vision_dtype", "bf16", "--device", "cpu"]))
