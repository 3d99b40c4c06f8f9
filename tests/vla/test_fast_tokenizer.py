"""FAST tokens: the DCT is orthonormal, chunks round-trip within the rounding's bound and compress, the tokenizer
saves and loads with a checkpoint, and ids that do not decode to a whole chunk give a defined chunk, never an
exception."""

from __future__ import annotations

import numpy as np
import pytest

from prismatic.vla.fast_tokenizer import FastTokenizer, dct_matrix, round_trip_error

T, D = 8, 4


def smooth_chunks(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Chunks like a robot's: slow sinusoids with a random offset per dimension, a little noise, in [-1, 1]."""
    t = np.linspace(0, 1, T)[:, None]
    out = []
    for _ in range(n):
        offset, amp, freq = rng.uniform(-0.6, 0.6, D), rng.uniform(0, 0.3, D), rng.uniform(0.2, 1.0, D)
        out.append(np.clip(offset + amp * np.sin(2 * np.pi * freq * t) + rng.normal(0, 0.01, (T, D)), -1, 1))
    return out


@pytest.fixture(scope="module")
def data() -> tuple[list[np.ndarray], list[np.ndarray]]:
    rng = np.random.default_rng(0)
    return smooth_chunks(rng, 400), smooth_chunks(rng, 100)


def test_the_dct_is_orthonormal_dct_ii() -> None:
    c = dct_matrix(T)
    np.testing.assert_allclose(c @ c.T, np.eye(T), atol=1e-12)
    np.testing.assert_allclose(c[0], np.full(T, 1 / np.sqrt(T)))
    x = np.arange(T, dtype=float)
    k = 3  # DCT-II by its definition, orthonormal scaling
    assert np.isclose((c @ x)[k], np.sqrt(2 / T) * sum(x[t] * np.cos(np.pi * (t + 0.5) * k / T) for t in range(T)))


def test_held_out_chunks_round_trip_within_the_rounding_bound_and_compress(data) -> None:
    train, held_out = data
    errors = {}
    for scale in (10.0, 100.0):
        tok = FastTokenizer.train(train, T, D, scale=scale, vocab_size=1024)
        stats = round_trip_error(tok, held_out)
        # each coefficient is off by at most 0.5 / scale, so each action by at most sqrt(T) * 0.5 / scale
        assert stats["max_abs_error"] <= np.sqrt(T) * 0.5 / scale + 1e-9
        errors[scale] = stats
    assert errors[100.0]["mean_abs_error"] < errors[10.0]["mean_abs_error"] < 0.03
    assert errors[10.0]["ids_per_chunk"] < 0.5 * T * D  # the zeros of the high frequencies merge away
    assert errors[10.0]["ids_per_chunk"] < errors[100.0]["ids_per_chunk"]


def test_low_frequencies_of_every_dimension_come_first(data) -> None:
    tok = FastTokenizer.train(data[0], T, D)
    chunk = np.zeros((T, D))
    chunk[:, 2] = 0.5  # a constant: only dimension 2's DC coefficient is non-zero
    values = tok.coefficients(chunk)
    assert values.shape == (T * D,) and np.nonzero(values)[0].tolist() == [2]
    assert values[2] == round(0.5 * np.sqrt(T) * 10)


def test_save_and_load_give_the_same_ids_and_chunks(data, tmp_path) -> None:
    tok = FastTokenizer.train(data[0], T, D)
    tok.save(tmp_path / "ckpt")
    loaded = FastTokenizer.load(tmp_path / "ckpt")
    assert loaded.config == tok.config and loaded.vocab_size == tok.vocab_size <= 1024
    for c in data[1][:20]:
        ids = tok.encode(c)
        assert loaded.encode(c) == ids
        np.testing.assert_array_equal(loaded.decode(ids)[0], tok.decode(ids)[0])
    with pytest.raises(FileNotFoundError, match="holds no FAST tokenizer"):
        FastTokenizer.load(tmp_path / "empty")


def test_ids_that_are_not_a_whole_chunk_decode_to_a_defined_chunk(data) -> None:
    tok = FastTokenizer.train(data[0], T, D)
    chunk = data[1][0]
    ids = tok.encode(chunk)
    full, complete = tok.decode(ids)
    assert complete and np.abs(full - chunk).max() <= np.sqrt(T) * 0.05 + 1e-9
    for bad in ([], ids[:1], ids + ids, [-1, *ids], [10**6, *ids]):
        out, complete = tok.decode(bad)
        assert not complete and out.shape == (T, D) and np.all(np.isfinite(out))
    zeros, _ = tok.decode([])
    np.testing.assert_allclose(zeros, 0.0)
    skipped, _ = tok.decode([10**6, *ids])  # an id outside the vocabulary is skipped, the rest decodes
    np.testing.assert_array_equal(skipped, full)


def test_bad_input_names_the_problem(data) -> None:
    tok = FastTokenizer.train(data[0], T, D)
    with pytest.raises(ValueError, match=r"chunks of shape \(8, 4\), got \(4, 8\)"):
        tok.encode(np.zeros((D, T)))
    with pytest.raises(ValueError, match="non-finite"):
        tok.encode(np.full((T, D), np.nan))
    with pytest.raises(ValueError, match="lower the scale or raise the vocabulary"):
        FastTokenizer.train(data[0], T, D, scale=10_000.0, vocab_size=256)
    far = np.full((T, D), 1.0)
    far[0] = -1.0  # coefficients beyond the training range are clipped, not an error
    out, complete = tok.decode(tok.encode(far))
    assert complete and np.all(np.isfinite(out))
