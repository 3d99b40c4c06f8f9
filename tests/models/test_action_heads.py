"""Action heads: the parallel heads' attention mask holds on stock transformers (eager, sdpa, w8a8's bf16), chunks have the
documented shapes, released-layout round trips keep every head, and the release's tokens head is unchanged."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from prismatic.conf.models import ModelConfig
from prismatic.models.materialize import build_processor, build_tokenizer, build_vla, vla_config
from prismatic.models.w8a8 import BF16_ATTENTION, bf16_llm_attention
from prismatic.vla.prompting import vla_prompt
from tiny_models import TINY_MODEL, random_image, tiny_norm_stats

CHUNK, DIM = 3, 7


def tiny(head: str, attn: str = "sdpa", chunk: int = CHUNK, seed: int = 0, flow_context: str = "slots"):
    model_cfg = ModelConfig.named(TINY_MODEL)
    tokenizer = build_tokenizer(model_cfg)
    config = vla_config(model_cfg, tiny_norm_stats(DIM), tokenizer, action_head=head, action_chunk=chunk,
                        action_dim=DIM, flow_context=flow_context)
    config.text_config._attn_implementation = "sdpa" if attn == BF16_ATTENTION else attn
    torch.manual_seed(seed)
    model = build_vla(config).eval()
    if attn == BF16_ATTENTION:  # w8a8's attention function, registered with transformers
        assert bf16_llm_attention(model.language_model)
    return model, build_processor(config, tokenizer)


def parallel_inputs(model, processor, rng, n: int = 1):
    inputs = processor([vla_prompt("pick up the cup")] * n, [random_image(rng, 64) for _ in range(n)])
    ids, mask = model._left_align(inputs["input_ids"], inputs["attention_mask"])
    k = CHUNK * DIM
    ids = torch.cat([ids, torch.full((n, k), model.placeholder_id)], 1)
    mask = torch.cat([mask, torch.ones(n, k, dtype=mask.dtype)], 1)
    return ids, mask, inputs["pixel_values"]


def hidden_at_outputs(model, ids, mask, pixels, perturb_at: int | None) -> torch.Tensor:
    """Final hidden states of every multimodal position, with the first decoder layer's input shifted at one
    multimodal position (where the layers read their input, after the placeholders are filled in)."""
    captured = {}

    def shift(_module, args, kwargs):
        if perturb_at is None:
            return None
        if args:
            hidden = args[0].clone()
            hidden[:, perturb_at] += 1.0
            return (hidden, *args[1:]), kwargs
        hidden = kwargs["hidden_states"].clone()
        hidden[:, perturb_at] += 1.0
        return args, {**kwargs, "hidden_states": hidden}

    def grab(_module, _args, output):
        captured["h"] = output.last_hidden_state

    layer0 = model.language_model.model.layers[0]
    handles = [layer0.register_forward_pre_hook(shift, with_kwargs=True),
               model.language_model.model.register_forward_hook(grab)]
    try:
        model(input_ids=ids, attention_mask=mask, pixel_values=pixels)
    finally:
        for h in handles:
            h.remove()
    return captured["h"]


@pytest.mark.parametrize("attn", ["eager", "sdpa", BF16_ATTENTION])
def test_placeholders_attend_to_each_other_and_the_prompt_stays_causal(attn, rng) -> None:
    """The mask of the module docstring, through stock transformers: a later placeholder's input reaches an earlier
    placeholder's output; a prompt position's input reaches what follows it and nothing before it."""
    model, processor = tiny("l1", attn)
    ids, mask, pixels = parallel_inputs(model, processor, rng)
    n_text, n_patches, k = ids.shape[1], model.num_patches, CHUNK * DIM
    base = hidden_at_outputs(model, ids, mask, pixels, None)
    # text position -> multimodal position: BOS at 0, patches after it
    mm = lambda t: t if t == 0 else t + n_patches  # noqa: E731
    changed = lambda h: (h - base).abs().amax(-1)[0] > 1e-6  # noqa: E731

    last = mm(n_text - 1)
    moved = changed(hidden_at_outputs(model, ids, mask, pixels, last))  # the last placeholder
    first_placeholder = mm(n_text - k)
    assert moved[first_placeholder:last].all(), "earlier placeholders do not see a later one"
    assert not moved[:first_placeholder].any(), "the prompt sees a placeholder"

    prompt_pos = mm(3)  # a word of the prompt
    moved = changed(hidden_at_outputs(model, ids, mask, pixels, prompt_pos))
    assert not moved[:prompt_pos].any(), "a prompt position is seen by what comes before it"
    assert moved[prompt_pos:].all(), "a prompt position is not seen by what follows it"


def test_eager_and_sdpa_give_the_same_parallel_actions(rng) -> None:
    a, processor = tiny("l1", "eager")
    b, _ = tiny("l1", "sdpa")
    b.load_state_dict(a.state_dict())
    inputs = processor(vla_prompt("open the drawer"), random_image(rng, 64))
    np.testing.assert_allclose(a.predict_action(**inputs), b.predict_action(**inputs), atol=1e-5)


def test_flash_attention_is_refused_for_parallel_heads() -> None:
    with pytest.raises(ValueError, match="does not take: use attn_implementation sdpa or eager"):
        tiny("tokens-parallel", "flash_attention_2")


@pytest.mark.parametrize("head", ["tokens", "tokens-parallel", "l1", "flow"])
def test_chunk_shapes_and_batch_rows_equal_single_calls(head, rng) -> None:
    model, processor = tiny(head)
    images = [random_image(rng, 64) for _ in range(2)]
    prompts = [vla_prompt("pick up the cup"), vla_prompt("open the top drawer of the cabinet")]
    one = model.predict_action(**processor(prompts[0], images[0]))
    both = model.predict_action(**processor(prompts, images))
    assert one.shape == (CHUNK, DIM) and both.shape == (2, CHUNK, DIM)
    np.testing.assert_allclose(both[0], one, atol=1e-5)


def test_the_release_head_keeps_its_shape_and_has_no_new_parameters(rng) -> None:
    model, processor = tiny("tokens", chunk=1)
    reference, _ = tiny("tokens", chunk=1)
    assert model.predict_action(**processor(vla_prompt("x"), random_image(rng, 64))).shape == (DIM,)
    assert not hasattr(model, "action_head") and model.state_dict().keys() == reference.state_dict().keys()


@pytest.mark.parametrize(("head", "context"), [("tokens-parallel", "slots"), ("l1", "slots"), ("flow", "slots"),
                                               ("flow", "prefix")])
def test_every_head_round_trips_through_the_released_layout(head, context, tmp_path, rng) -> None:
    import json

    from transformers import AutoModelForImageTextToText

    import prismatic  # noqa: F401
    from prismatic.models.checkpoint import save_checkpoint

    model, processor = tiny(head, flow_context=context)
    if head == "flow":  # a non-default number of integration steps travels in config.json
        model.config.flow_steps = model.action_head.steps = 4
    save_checkpoint(model, processor, tmp_path / "ckpt")
    written = json.loads((tmp_path / "ckpt" / "config.json").read_text())
    assert written["flow_steps"] == (4 if head == "flow" else 10)
    loaded = AutoModelForImageTextToText.from_pretrained(tmp_path / "ckpt")
    assert loaded.config.action_head == head and loaded.config.action_chunk == CHUNK
    if head == "flow":
        assert loaded.action_head.steps == 4
        assert written["flow_context"] == loaded.action_head.context == context
    inputs = processor(vla_prompt("stack the blocks"), random_image(rng, 64))
    np.testing.assert_allclose(loaded.predict_action(**inputs), model.predict_action(**inputs), atol=1e-6)


def test_l1_head_parameter_count_on_the_7b() -> None:
    config = vla_config(ModelConfig.named("prism-dinosiglip-224px+7b"), action_head="l1", action_chunk=8, action_dim=7)
    model = build_vla(config, device="meta")
    n = sum(p.numel() for p in model.action_head.parameters())
    assert 130e6 < n < 160e6, n  # OpenVLA-OFT's head: about 150 M


def test_flow_head_parameter_count_on_the_7b() -> None:
    config = vla_config(ModelConfig.named("prism-dinosiglip-224px+7b"), action_head="flow", action_chunk=8,
                        action_dim=7)
    model = build_vla(config, device="meta")
    n = sum(p.numel() for p in model.action_head.parameters())
    h, dh = 4096, 7 * 4096  # the LLM width; one chunk step's 7 slot states, concatenated
    expected = (8 * 7 * h  # the slots' queries
                + 2 * dh + dh * h + h  # condition: LayerNorm, Linear
                + 7 * h + h  # the noisy actions' embedding
                + 2 * (h * h + h)  # the time MLP
                + h * h + h + h * 7 + 7)  # the velocity MLP
    assert n == expected == 168_136_711, n
