import numpy as np
import pytest
import torch
from tiny_models import make_tiny_vla, random_image, tiny_norm_stats

from prismatic.models.modeling_prismatic import IGNORE_INDEX
from prismatic.models.sequence import splice_patches
from prismatic.vla.prompting import vla_prompt
from prismatic.vla.normalization import unnormalize_actions

INSTRUCTIONS = ["open the drawer", "press the red button from the top", "push the puck to the goal"]


def test_splice_puts_patches_after_the_first_attended_token() -> None:
    text = torch.tensor([[1, 2, 3], [0, 1, 2]])
    patches = torch.tensor([[9, 9], [8, 8]])
    out = splice_patches(text, patches, torch.tensor([0, 1]))
    assert out.tolist() == [[1, 9, 9, 2, 3], [0, 1, 8, 8, 2]]


def test_forward_shapes_labels_and_mask(tiny_vla, rng) -> None:
    model, processor = tiny_vla
    inputs = processor([vla_prompt(i) for i in INSTRUCTIONS[:2]], [random_image(rng), random_image(rng)])
    labels = inputs["input_ids"].clone()
    labels[:, :-3] = IGNORE_INDEX
    out = model(**inputs, labels=labels)
    batch, length = inputs["input_ids"].shape
    p = model.num_patches
    assert out.logits.shape == (batch, length + p, model.config.text_config.vocab_size)
    assert out.labels.shape == (batch, length + p) and out.attention_mask.shape == (batch, length + p)
    assert (out.labels[:, 1: 1 + p] == IGNORE_INDEX).all() and (out.attention_mask[:, 1: 1 + p] == 1).all()
    torch.testing.assert_close(out.labels[:, 1 + p:], labels[:, 1:])
    torch.testing.assert_close(out.attention_mask[:, 1 + p:], inputs["attention_mask"][:, 1:])
    # the loss is the mean next-token cross-entropy over the labelled positions only
    shift_logits, shift_labels = out.logits[:, :-1].float(), out.labels[:, 1:]
    expected = torch.nn.functional.cross_entropy(shift_logits.reshape(-1, shift_logits.shape[-1]),
                                                 shift_labels.reshape(-1), ignore_index=IGNORE_INDEX)
    torch.testing.assert_close(out.loss, expected)


def test_projector_features_and_pixel_value_errors(tiny_vla, rng) -> None:
    model, processor = tiny_vla
    inputs = processor(vla_prompt("open the drawer"), random_image(rng))
    out = model(**inputs, output_projector_features=True)
    assert out.projector_features.shape == (1, model.num_patches, model.config.text_config.hidden_size)
    with pytest.raises(ValueError, match=r"pixel_values must have shape \[B, 6, 112, 112\]"):
        model(input_ids=inputs["input_ids"], pixel_values=torch.zeros(1, 6, 224, 224))
    with pytest.raises(ValueError, match="one image per prompt"):
        model(input_ids=inputs["input_ids"], pixel_values=torch.zeros(2, 6, 112, 112))


def chain_model(action_tokens: list[int]):
    """A tiny VLA that, whatever the image, answers "▁" with ``action_tokens`` in order.

    With attention and MLP outputs zeroed, each position's final hidden state is its own token embedding; token
    embeddings for the chain are orthogonal directions, and the LM head maps direction k to the (k+1)-th token.
    """
    model, processor = make_tiny_vla(seed=1)
    lm = model.language_model
    chain = [model.config.space_token_id, *action_tokens]
    with torch.no_grad():
        for layer in lm.model.layers:
            layer.self_attn.o_proj.weight.zero_()
            layer.mlp.down_proj.weight.zero_()
        emb, head = lm.get_input_embeddings().weight, lm.get_output_embeddings().weight
        head.zero_()
        for k, tok in enumerate(chain):
            emb[tok].zero_()
            emb[tok, k] = 1.0
            if k + 1 < len(chain):
                head[chain[k + 1]] += 10.0 * torch.nn.functional.one_hot(torch.tensor(k), emb.shape[1]).float()
    return model, processor


def test_predict_action_decodes_and_unnormalizes_known_tokens(rng) -> None:
    tokens = [1279, 1200, 1100, 1152, 1030, 1025, 1250]
    model, processor = chain_model(tokens)
    action = model.predict_action(**processor(vla_prompt("open the drawer"), random_image(rng)), unnorm_key="tiny_ds")
    centers = (np.linspace(-1, 1, 256)[:-1] + np.linspace(-1, 1, 256)[1:]) / 2
    normalized = centers[np.clip(1280 - np.array(tokens) - 1, 0, 254)]
    stats = tiny_norm_stats()["tiny_ds"]["action"]
    q01, q99 = np.array(stats["q01"]), np.array(stats["q99"])
    expected = np.where(stats["mask"], 0.5 * (normalized + 1) * (q99 - q01) + q01, normalized)
    assert action.shape == (7,)
    np.testing.assert_allclose(action, expected)
    np.testing.assert_allclose(action, unnormalize_actions(normalized, stats))
    # a prompt that already ends in "▁" is not extended twice
    inputs = processor(vla_prompt("open the drawer"), random_image(rng))
    with_space = torch.cat([inputs["input_ids"], torch.tensor([[model.config.space_token_id]])], dim=1)
    again = model.predict_action(input_ids=with_space, pixel_values=inputs["pixel_values"], unnorm_key="tiny_ds")
    np.testing.assert_allclose(again, expected)


def test_batched_rows_equal_single_calls_and_generate(tiny_vla, rng) -> None:
    model, processor = tiny_vla
    images = [random_image(rng) for _ in INSTRUCTIONS]
    prompts = [vla_prompt(i) for i in INSTRUCTIONS]
    batch = processor(prompts, images)  # right-padded, as the processor pads
    batched = model.predict_action(**batch, unnorm_key="tiny_ds")
    singles = np.stack([model.predict_action(**processor(p, im), unnorm_key="tiny_ds") for p, im in zip(prompts, images)])
    assert batched.shape == (3, 7)
    np.testing.assert_array_equal(batched, singles)
    assert len({tuple(r) for r in singles}) > 1  # the test means something only if rows differ
    # the fast greedy loop and HF generate give the same token ids, single and batched
    ids, mask = model._left_align(batch["input_ids"], batch["attention_mask"])
    fast = model.greedy_action_tokens(ids, mask, batch["pixel_values"], 7)
    slow = model.generate_action_tokens(ids, mask, batch["pixel_values"], 7)
    torch.testing.assert_close(fast, slow)
    torch.testing.assert_close(model.greedy_action_tokens(ids, mask, batch["pixel_values"], 7, static_cache=True), fast)
    np.testing.assert_array_equal(model.predict_action(**batch, unnorm_key="tiny_ds", use_generate=True), batched)


def test_predict_action_static_cache_gives_the_same_ids(tiny_vla, rng, monkeypatch) -> None:
    model, processor = tiny_vla
    batch = processor([vla_prompt(i) for i in INSTRUCTIONS], [random_image(rng) for _ in INSTRUCTIONS])
    seen: list[tuple[bool, torch.Tensor]] = []
    greedy = type(model).greedy_action_tokens

    def spy(self, *args, static_cache=False, **kwargs):
        out = greedy(self, *args, static_cache=static_cache, **kwargs)
        seen.append((static_cache, out))
        return out

    monkeypatch.setattr(type(model), "greedy_action_tokens", spy)
    default = model.predict_action(**batch, unnorm_key="tiny_ds")
    static = model.predict_action(**batch, unnorm_key="tiny_ds", static_cache=True)
    assert [s for s, _ in seen] == [False, True]  # after the alignment: predict_action routes both the same way
    torch.testing.assert_close(seen[1][1], seen[0][1], rtol=0, atol=0)
    np.testing.assert_array_equal(static, default)
    with pytest.raises(ValueError, match="static_cache"):
        model.predict_action(**batch, unnorm_key="tiny_ds", static_cache=True, use_generate=True)


def test_left_align_appends_space_and_extends_the_mask(tiny_vla) -> None:
    model, _ = tiny_vla
    space = model.config.space_token_id
    ids = torch.tensor([[1, 5, 6, 0], [1, 7, space, 0]])
    mask = torch.tensor([[1, 1, 1, 0], [1, 1, 1, 0]])
    out_ids, out_mask = model._left_align(ids, mask)
    pad = model.config.pad_token_id
    assert out_ids.tolist() == [[1, 5, 6, space], [pad, 1, 7, space]]
    assert out_mask.tolist() == [[1, 1, 1, 1], [0, 1, 1, 1]]


def test_unknown_unnorm_key_lists_valid_keys(rng) -> None:
    stats = {**tiny_norm_stats(key="bridge_orig"), **tiny_norm_stats(key="fractal20220817_data")}
    model, processor = make_tiny_vla(norm_stats=stats)
    inputs = processor(vla_prompt("open the drawer"), random_image(rng))
    with pytest.raises(ValueError, match=r"valid keys: \['bridge_orig', 'fractal20220817_data'\]"):
        model.predict_action(**inputs, unnorm_key="libero")
    with pytest.raises(ValueError, match="pass unnorm_key"):
        model.predict_action(**inputs)
    assert model.predict_action(**inputs, unnorm_key="bridge_orig").shape == (7,)


def test_action_dim_follows_the_statistics(rng) -> None:
    model, processor = make_tiny_vla(norm_stats=tiny_norm_stats(action_dim=4, key="metaworld"))
    action = model.predict_action(**processor(vla_prompt("reach the goal"), random_image(rng)))
    assert action.shape == (4,)
