"""More inputs (OpenVLA-OFT): a wrist camera through the same fused backbone and the robot state as one token.
Both really change the output, sit where the layout says, round-trip through the released layout, and wrong
shapes fail with errors that say what was expected."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from transformers import AutoModelForImageTextToText

from prismatic.conf.models import ModelConfig
from prismatic.models.checkpoint import load_checkpoint, save_checkpoint
from prismatic.models.materialize import build_processor, build_tokenizer, build_vla, vla_config
from prismatic.vla.prompting import vla_prompt
from tiny_models import TINY_MODEL, random_image, tiny_norm_stats

DIM, PROPRIO = 7, 4


def norm_stats() -> dict:
    stats = tiny_norm_stats(DIM)
    stats["tiny_ds"]["proprio"] = {"mean": [0.0] * PROPRIO, "std": [1.0] * PROPRIO, "min": [-2.0] * PROPRIO,
                                   "max": [2.0] * PROPRIO, "q01": [-1.0] * PROPRIO, "q99": [1.0] * PROPRIO}
    return stats


def tiny(head: str = "l1", views: int = 2, proprio: int = PROPRIO, chunk: int = 2):
    model_cfg = ModelConfig.named(TINY_MODEL)
    tokenizer = build_tokenizer(model_cfg)
    config = vla_config(model_cfg, norm_stats(), tokenizer, action_head=head, action_chunk=chunk, action_dim=DIM,
                        num_images_in_input=views, proprio_dim=proprio)
    torch.manual_seed(0)
    return build_vla(config).eval(), build_processor(config, tokenizer)


@pytest.fixture(scope="module")
def l1_model():
    return tiny("l1")


def test_views_are_stacked_along_channels_and_patches_concatenated(l1_model, rng) -> None:
    model, processor = l1_model
    primary, wrist = random_image(rng, 64), random_image(rng, 64)
    pixels = processor(vla_prompt("pick"), [primary, wrist])["pixel_values"]
    single = processor.image_processor.transform
    assert pixels.shape == (1, 2 * 6, 112, 112)  # two views x (DINO + SigLIP) x RGB
    assert torch.equal(pixels[0, :6], single(primary)) and torch.equal(pixels[0, 6:], single(wrist))
    per_view = model.vision_backbone.num_patches
    assert model.num_patches == 2 * per_view + 1  # both views' patches, then the state token
    block = model.embed_observation(pixels, torch.zeros(1, PROPRIO))
    assert block.shape == (1, model.num_patches, model.config.text_config.hidden_size)
    # primary first, then wrist: each view's patches are what that view alone projects to
    alone = model.projector(model.vision_backbone(pixels[:, 6:]))
    torch.testing.assert_close(block[:, per_view: 2 * per_view], alone)


def test_wrist_image_and_proprio_change_the_actions(l1_model, rng) -> None:
    model, processor = l1_model
    primary, wrist = random_image(rng, 64), random_image(rng, 64)
    state = np.array([0.1, -0.2, 0.3, 0.5])
    base = model.predict_action(**processor(vla_prompt("pick"), [primary, wrist]), proprio=state)
    assert base.shape == (2, DIM)
    other_wrist = model.predict_action(**processor(vla_prompt("pick"), [primary, random_image(rng, 64)]), proprio=state)
    other_state = model.predict_action(**processor(vla_prompt("pick"), [primary, wrist]),
                                       proprio=state + np.array([0.5, 0, 0, 0]))
    # an input the model ignored would give bit-equal actions (the repeat below is bit-equal)
    assert np.abs(base - other_wrist).max() > 1e-6
    assert np.abs(base - other_state).max() > 1e-6
    again = model.predict_action(**processor(vla_prompt("pick"), [primary, wrist]), proprio=state)
    np.testing.assert_array_equal(base, again)


def test_a_batch_with_proprio_equals_its_single_calls(l1_model, rng) -> None:
    model, processor = l1_model
    obs = [[random_image(rng, 64), random_image(rng, 64)] for _ in range(2)]
    states = np.array([[0.1, 0.2, 0.3, 0.4], [-0.4, 0.0, 0.9, -1.0]])
    prompts = [vla_prompt("pick"), vla_prompt("open the drawer slowly")]
    batch = model.predict_action(**processor(prompts, obs), proprio=states)
    for i in range(2):
        one = model.predict_action(**processor(prompts[i], obs[i]), proprio=states[i])
        np.testing.assert_allclose(batch[i], one, atol=1e-5)


def test_state_token_is_normalized_with_the_dataset_statistics(l1_model, rng) -> None:
    model, _ = l1_model
    normalized = model.normalized_proprio(np.array([0.5, -3.0, 0.0, 1.0]), "tiny_ds", 1)
    # bounds_q99 with q01 = -1, q99 = 1: identity inside the bounds, clipped outside
    torch.testing.assert_close(normalized, torch.tensor([[0.5, -1.0, 0.0, 1.0]]))


def test_tokens_head_logits_depend_on_wrist_and_state(rng) -> None:
    model, processor = tiny("tokens", chunk=1)
    primary, wrist = random_image(rng, 64), random_image(rng, 64)
    inputs = processor(vla_prompt("pick"), [primary, wrist])

    def logits(pixels, state):
        return model(input_ids=inputs["input_ids"], attention_mask=inputs["attention_mask"], pixel_values=pixels,
                     proprio=torch.tensor([state])).logits[0, -1]

    base = logits(inputs["pixel_values"], [0.0] * PROPRIO)
    other = processor(vla_prompt("pick"), [primary, random_image(rng, 64)])["pixel_values"]
    assert (logits(other, [0.0] * PROPRIO) - base).abs().max() > 1e-4
    assert (logits(inputs["pixel_values"], [0.7, 0, 0, 0]) - base).abs().max() > 1e-4
    # the greedy loop, the static cache and generate agree with the state input too
    state = np.array([0.2, 0.1, 0.0, -0.3])
    greedy = model.predict_action(**inputs, proprio=state)
    np.testing.assert_array_equal(greedy, model.predict_action(**inputs, proprio=state, static_cache=True))
    np.testing.assert_array_equal(greedy, model.predict_action(**inputs, proprio=state, use_generate=True))


def test_wrong_inputs_fail_clearly(l1_model, rng) -> None:
    model, processor = l1_model
    primary = random_image(rng, 64)
    inputs = processor(vla_prompt("pick"), [primary, primary])
    with pytest.raises(ValueError, match="needs proprio"):
        model.predict_action(**inputs)
    with pytest.raises(ValueError, match=r"proprio must have shape \(4,\)"):
        model.predict_action(**inputs, proprio=np.zeros(3))
    with pytest.raises(ValueError, match="2 camera views per observation"):
        processor(vla_prompt("pick"), primary)
    with pytest.raises(ValueError, match=r"\[B, 12, 112, 112\].*2 camera views"):
        model.predict_action(input_ids=inputs["input_ids"], pixel_values=inputs["pixel_values"][:, :6],
                             proprio=np.zeros(PROPRIO))
    single, single_processor = tiny("l1", views=1, proprio=0)
    with pytest.raises(ValueError, match="takes no proprio"):
        single.predict_action(**single_processor(vla_prompt("pick"), primary), proprio=np.zeros(PROPRIO))


def test_inputs_round_trip_through_the_released_layout(l1_model, rng, tmp_path) -> None:
    model, processor = l1_model
    save_checkpoint(model, processor, tmp_path / "ckpt")
    config = json.loads((tmp_path / "ckpt" / "config.json").read_text())
    assert config["num_images_in_input"] == 2 and config["proprio_dim"] == PROPRIO
    assert json.loads((tmp_path / "ckpt" / "preprocessor_config.json").read_text())["num_images_in_input"] == 2
    loaded, loaded_processor = load_checkpoint(tmp_path / "ckpt")
    auto = AutoModelForImageTextToText.from_pretrained(tmp_path / "ckpt").eval()
    obs, state = [random_image(rng, 64), random_image(rng, 64)], np.array([0.3, 0.2, -0.1, 0.0])
    want = model.predict_action(**processor(vla_prompt("pick"), obs), proprio=state)
    np.testing.assert_allclose(loaded.predict_action(**loaded_processor(vla_prompt("pick"), obs), proprio=state),
                               want, atol=1e-6)
    np.testing.assert_allclose(auto.predict_action(**loaded_processor(vla_prompt("pick"), obs), proprio=state),
                               want, atol=1e-6)


def test_single_view_files_keep_the_release_fields(tmp_path) -> None:
    model, processor = tiny("tokens", views=1, proprio=0, chunk=1)
    save_checkpoint(model, processor, tmp_path / "ckpt")
    assert "num_images_in_input" not in json.loads((tmp_path / "ckpt" / "preprocessor_config.json").read_text())
    assert not hasattr(model, "proprio_projector")
