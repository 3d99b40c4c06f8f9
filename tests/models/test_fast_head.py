"""The ``fast`` head in the model: FAST ids take the LLM's last ids, a target is ``[ids..., EOS]``, greedy decoding
stops at EOS (eager, static cache and ``generate`` agree), an undecodable generation gives the defined fallback and
is counted, the tokenizer travels in ``config.json``, and a tiny model trained on one sample decodes its chunk."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from prismatic.conf.models import ModelConfig
from prismatic.models.checkpoint import load_checkpoint, save_checkpoint
from prismatic.models.materialize import build_processor, build_tokenizer, build_vla, vla_config
from prismatic.vla.datasets import RLDSBatchTransform
from prismatic.vla.fast_tokenizer import FastActionIds, FastTokenizer
from prismatic.vla.normalization import normalize
from prismatic.vla.prompting import vla_prompt
from tiny_models import TINY_MODEL, random_image, tiny_norm_stats

K, D = 4, 7


def smooth_chunks(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    t = np.linspace(0, 1, K)[:, None]
    return [np.clip(rng.uniform(-0.6, 0.6, D) + rng.uniform(0, 0.3, D) * np.sin(2 * np.pi * t), -1, 1)
            for _ in range(n)]


@pytest.fixture(scope="module")
def fast() -> FastTokenizer:
    return FastTokenizer.train(smooth_chunks(np.random.default_rng(0), 300), K, D, scale=10.0, vocab_size=200)


def fast_model(fast: FastTokenizer, seed: int = 0):
    model_cfg = ModelConfig.named(TINY_MODEL)
    tokenizer = build_tokenizer(model_cfg)
    config = vla_config(model_cfg, tiny_norm_stats(), tokenizer, action_head="fast", action_chunk=K, action_dim=D)
    config.fast_tokenizer = fast.to_dict()
    torch.manual_seed(seed)
    return build_vla(config).eval(), build_processor(config, tokenizer)


def test_fast_ids_are_the_last_ids_of_the_vocabulary_and_decode_until_eos(fast) -> None:
    ids = FastActionIds(fast, 1280)
    chunk = smooth_chunks(np.random.default_rng(1), 1)[0]
    encoded = ids.encode(chunk)
    assert encoded.ndim == 1 and len(encoded) < K * D  # compressed
    assert ids.action_token_begin_idx == 1280 - fast.vocab_size - 1
    assert np.all((encoded > ids.action_token_begin_idx) & (encoded < 1280))
    np.testing.assert_array_equal(encoded, 1279 - np.array(fast.encode(chunk)))
    back = ids.decode(np.concatenate([encoded, [2, 1279, 1279]]))  # what follows EOS is not read
    assert np.abs(back - chunk).max() <= 0.5 / 10 * np.sqrt(K) + 1e-9  # the rounding's bound at scale 10
    rows = ids.decode(np.stack([np.concatenate([encoded, [2]]), np.concatenate([encoded, [2]])]))
    assert rows.shape == (2, K, D) and ids.incomplete == 0
    with pytest.raises(ValueError, match="fast_vocab_size"):
        FastActionIds(fast, fast.vocab_size + 2)


def test_a_training_target_is_the_fast_ids_then_eos(fast) -> None:
    model, processor = fast_model(fast)
    transform = RLDSBatchTransform(model.action_tokenizer, processor.tokenizer, processor.image_processor.transform)
    chunk = smooth_chunks(np.random.default_rng(2), 1)[0].astype(np.float32)
    sample = {"observation": {"image_primary": random_image(np.random.default_rng(0), 64)[None]},
              "action": chunk, "language_instruction": b"pick up the cube", "dataset_name": b"tiny_ds"}
    out = transform(sample)
    expected = model.action_tokenizer.encode(chunk).tolist() + [processor.tokenizer.eos_token_id]
    assert out["input_ids"][-len(expected):].tolist() == expected
    supervised = out["labels"][out["labels"] != -100].tolist()
    assert supervised == expected


def eos_leaning_model(fast: FastTokenizer, rng: np.random.Generator):
    """A model whose LM head picks only FAST ids or EOS (so generations end at varying lengths), and two prompts."""
    model, processor = fast_model(fast)
    with torch.no_grad():
        head = model.get_output_embeddings().weight
        head[: model.action_tokenizer.action_token_begin_idx + 1].mul_(0.0)
        head[2].normal_(0, 2.0)
        head[model.base_vocab_size:].mul_(0.0)
    inputs = processor([vla_prompt("open the drawer"), vla_prompt("close it")],
                       [random_image(rng, 64), random_image(rng, 64)], padding=True)
    return model, inputs


def test_greedy_decoding_stops_at_eos_and_the_three_decoders_agree(fast) -> None:
    model, inputs = eos_leaning_model(fast, np.random.default_rng(1))  # images whose first row emits EOS at once
    eager = model.predict_action(**inputs)
    assert eager.shape == (2, K, D) and np.isfinite(eager).all()
    np.testing.assert_allclose(model.predict_action(**inputs, static_cache=True), eager)
    np.testing.assert_allclose(model.predict_action(**inputs, use_generate=True), eager)
    ids, mask = model._left_align(inputs["input_ids"], inputs["attention_mask"])
    tokens = model.greedy_action_tokens(ids, mask, inputs["pixel_values"], K * D + 1, stop_id=2)
    # the row that reached EOS keeps it to the end (generate's padding); the other runs to the cap
    assert (tokens == 2).any(1).tolist() == [True, False] and tokens.shape[1] == K * D + 1
    assert (tokens[0] == 2).all() and not (tokens[1] == 2).any()


def test_the_loop_ends_once_every_row_has_stopped() -> None:
    from prismatic.models.decoding import _Stopper

    stopper = _Stopper(2, torch.tensor([5, 2]))
    assert not stopper.all_stopped()
    assert stopper.update(torch.tensor([7, 9])).tolist() == [7, 2]  # a stopped row is padded with the stop id
    assert not stopper.all_stopped()
    assert stopper.update(torch.tensor([2, 4])).tolist() == [2, 2] and stopper.all_stopped()
    never = _Stopper(None, torch.tensor([2, 2]))
    assert never.update(torch.tensor([2, 3])).tolist() == [2, 3] and not never.all_stopped()


@pytest.mark.slow
def test_the_compiled_decoder_stops_at_eos_with_the_eager_ids(fast, rng) -> None:
    torch._dynamo.reset()
    model, inputs = eos_leaning_model(fast, rng)
    np.testing.assert_allclose(model.predict_action(**inputs, compile=True), model.predict_action(**inputs))


def test_an_undecodable_generation_gives_the_fallback_chunk_and_is_counted(fast, rng) -> None:
    model, processor = fast_model(fast)
    with torch.no_grad():  # an LM head that never picks a FAST id
        model.get_output_embeddings().weight[model.action_tokenizer.action_token_begin_idx + 1:].fill_(0.0)
        model.get_output_embeddings().weight[:model.action_tokenizer.action_token_begin_idx + 1].mul_(0.0)
        model.get_output_embeddings().weight[2].fill_(-1.0)
    before = model.action_tokenizer.incomplete
    action = model.predict_action(**processor(vla_prompt("open the drawer"), random_image(rng, 64)))
    assert action.shape == (K, D)
    stats = tiny_norm_stats()["tiny_ds"]["action"]
    # all-zero DCT coefficients: the normalized chunk is 0 (the middle of each dimension's q01..q99)
    np.testing.assert_allclose(normalize(action, stats)[:, :-1], 0.0, atol=1e-6)
    assert model.action_tokenizer.incomplete == before + 1


def test_the_tokenizer_travels_in_config_json(fast, tmp_path, rng) -> None:
    model, processor = fast_model(fast)
    save_checkpoint(model, processor, tmp_path / "ckpt")
    loaded, loaded_processor = load_checkpoint(tmp_path / "ckpt")
    assert loaded.config.action_head == "fast" and loaded.config.fast_tokenizer == fast.to_dict()
    chunk = smooth_chunks(rng, 1)[0]
    np.testing.assert_array_equal(loaded.action_tokenizer.encode(chunk), model.action_tokenizer.encode(chunk))
    inputs = processor(vla_prompt("open the drawer"), random_image(rng, 64))
    np.testing.assert_allclose(loaded.predict_action(**inputs), model.predict_action(**inputs), atol=1e-6)


def test_a_fast_model_without_its_tokenizer_says_how_to_get_one(fast) -> None:
    model, _ = fast_model(fast)
    model.config.fast_tokenizer = None
    with pytest.raises(ValueError, match="no FAST tokenizer"):
        model.action_tokenizer


def test_trained_on_one_sample_it_decodes_that_chunk(fast) -> None:
    model, processor = fast_model(fast, seed=1)
    model.train()
    transform = RLDSBatchTransform(model.action_tokenizer, processor.tokenizer, processor.image_processor.transform)
    rng = np.random.default_rng(3)
    image = random_image(rng, 64)
    chunk = smooth_chunks(rng, 1)[0].astype(np.float32)
    sample = transform({"observation": {"image_primary": image[None]}, "action": chunk,
                        "language_instruction": b"pick up the cube", "dataset_name": b"tiny_ds"})
    batch = {"input_ids": sample["input_ids"][None], "labels": sample["labels"][None],
             "attention_mask": torch.ones_like(sample["input_ids"])[None], "pixel_values": sample["pixel_values"][None]}
    optimizer = torch.optim.AdamW(model.parameters(), lr=3e-3)
    for _ in range(60):
        loss = model(**batch).loss
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    model.eval()
    stats = tiny_norm_stats()["tiny_ds"]["action"]
    action = model.predict_action(**processor(vla_prompt("pick up the cube"), image))
    normalized = normalize(action, stats)
    assert loss.item() < 0.3, loss.item()  # from about 5
    bound = 0.5 / 10 * np.sqrt(K) + 1e-6  # what the rounding of the DCT coefficients can cost
    assert np.abs(normalized[:, :-1] - chunk[:, :-1]).max() <= bound
