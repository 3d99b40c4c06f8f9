"""FAST action tokens (Pertsch et al. 2025, arXiv 2501.09747): a normalized action chunk compressed into a short
sequence of ids, trained autoregressively like language.

Encoding a chunk ``[T, D]``: an orthonormal DCT-II along time for every dimension, times ``scale``, rounded to
integers; the integers flattened so that the lowest frequency of every dimension comes first (``[c0 d0, c0 d1, ...,
c1 d0, ...]``), written one character per integer, and compressed by byte-pair encoding trained on the dataset's own
chunks. Decoding inverts each step. Smooth chunks have most of their energy in the first coefficients, so the
rounded high frequencies are mostly zeros, which BPE merges into a few ids.

The merges are trained here, on the training data (:meth:`FastTokenizer.train`; HF ``tokenizers`` does the BPE),
and saved with the checkpoint (:meth:`save` / :meth:`load`): the reference's pretrained merges live on a hub.
A generated sequence need not decode to ``T x D`` integers; :meth:`decode` then pads the missing (highest)
frequencies with zeros or drops the extra ones and says so, and never raises in the control loop.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterable

import numpy as np

CONFIG_FILE = "fast_tokenizer.json"
BPE_FILE = "fast_bpe.json"
#: the first character of the alphabet: integers are written as ``chr(FIRST_CHAR + value - min_value)``, far from
#: control characters and surrogates so that every integer in a ±10,000 range has a plain one-character token
FIRST_CHAR = 0x4E00


def dct_matrix(n: int) -> np.ndarray:
    """The orthonormal DCT-II matrix ``C`` (``[n, n]``): ``C @ x`` transforms a length-``n`` signal, ``C.T`` inverts."""
    k, t = np.arange(n)[:, None], np.arange(n)[None, :]
    c = np.cos(np.pi * (t + 0.5) * k / n) * np.sqrt(2.0 / n)
    c[0] /= np.sqrt(2.0)
    return c


@dataclass(frozen=True)
class FastConfig:
    """What a trained FAST tokenizer needs besides its merges."""

    chunk: int  # T, actions per chunk
    action_dim: int  # D
    scale: float = 10.0
    vocab_size: int = 1024
    min_value: int = 0  # the integer range the alphabet covers (the training chunks'); encode clips to it
    max_value: int = 0


class FastTokenizer:
    """DCT + scale + round + BPE for chunks ``[T, D]`` of normalized actions; ids ``0 .. vocab_size - 1``.

    Build one with :meth:`train` on the dataset's normalized chunks, or :meth:`load` a saved one.
    """

    def __init__(self, config: FastConfig, bpe: "object") -> None:
        self.config, self._bpe = config, bpe
        self._dct = dct_matrix(config.chunk)

    # --- the integer sequence ----------------------------------------------------------------------------------

    def coefficients(self, chunk: np.ndarray) -> np.ndarray:
        """A chunk ``[T, D]`` -> its rounded, scaled DCT coefficients flattened low frequencies first, int64."""
        chunk = np.asarray(chunk, dtype=np.float64)
        want = (self.config.chunk, self.config.action_dim)
        if chunk.shape != want:
            raise ValueError(f"FAST encodes chunks of shape {want}, got {chunk.shape}")
        if not np.all(np.isfinite(chunk)):
            raise ValueError("FAST got a non-finite action (NaN or inf); check the normalization statistics")
        return np.rint(self._dct @ chunk * self.config.scale).astype(np.int64).reshape(-1)

    def from_coefficients(self, values: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`coefficients` (up to the rounding): ``[T * D]`` integers -> a chunk ``[T, D]``."""
        coeffs = np.asarray(values, dtype=np.float64).reshape(self.config.chunk, self.config.action_dim)
        return self._dct.T @ (coeffs / self.config.scale)

    def _text(self, values: Iterable[int]) -> str:
        lo, hi = self.config.min_value, self.config.max_value
        return "".join(chr(FIRST_CHAR + int(np.clip(v, lo, hi)) - lo) for v in values)

    # --- ids ---------------------------------------------------------------------------------------------------

    def encode(self, chunk: np.ndarray) -> list[int]:
        """A normalized chunk ``[T, D]`` -> FAST ids (a variable-length list). Coefficients outside the range seen
        in training are clipped to it."""
        return list(self._bpe.encode(self._text(self.coefficients(chunk))).ids)

    def decode(self, ids: Iterable[int]) -> tuple[np.ndarray, bool]:
        """FAST ids -> ``(chunk [T, D], complete)``. Ids outside the vocabulary are skipped; a sequence of too few
        integers gets its missing (highest-frequency) coefficients as zeros and one of too many loses its extra
        ones; ``complete`` is False whenever any of that happened, so the caller can count or log it."""
        lo = self.config.min_value
        n = self.config.chunk * self.config.action_dim
        values, complete = [], True
        for i in ids:
            token = self._bpe.id_to_token(int(i)) if 0 <= int(i) < self.config.vocab_size else None
            if token is None:
                complete = False
                continue
            values.extend(ord(c) - FIRST_CHAR + lo for c in token)
        if len(values) != n:
            complete = False
            values = (values + [0] * n)[:n]
        return self.from_coefficients(np.array(values)), complete

    # --- training and files ------------------------------------------------------------------------------------

    @classmethod
    def train(cls, chunks: Iterable[np.ndarray], chunk: int, action_dim: int, scale: float = 10.0,
              vocab_size: int = 1024) -> "FastTokenizer":
        """BPE merges learned on ``chunks`` (normalized, each ``[T, D]``), with a one-character alphabet for every
        integer between the smallest and the largest coefficient seen; ``vocab_size`` caps alphabet + merges."""
        from tokenizers import Tokenizer, models, trainers

        probe = cls(FastConfig(chunk, action_dim, scale, vocab_size, 0, 0), None)
        sequences = [probe.coefficients(c) for c in chunks]
        if not sequences:
            raise ValueError("FastTokenizer.train needs at least one chunk")
        lo, hi = int(min(s.min() for s in sequences)), int(max(s.max() for s in sequences))
        alphabet = hi - lo + 1
        if alphabet > vocab_size:
            raise ValueError(f"the coefficients span {alphabet} integers ({lo}..{hi}) at scale {scale}, more than "
                             f"vocab_size={vocab_size}; lower the scale or raise the vocabulary")
        config = FastConfig(chunk, action_dim, float(scale), int(vocab_size), lo, hi)
        text = cls(config, None)._text
        bpe = Tokenizer(models.BPE())
        trainer = trainers.BpeTrainer(vocab_size=vocab_size, min_frequency=2, show_progress=False,
                                      initial_alphabet=[chr(FIRST_CHAR + v) for v in range(alphabet)],
                                      limit_alphabet=alphabet, special_tokens=[])
        bpe.train_from_iterator((text(s) for s in sequences), trainer=trainer)
        return cls(config, bpe)

    def save(self, directory: str | os.PathLike) -> None:
        """Write the settings and the merges into ``directory`` (a checkpoint's)."""
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        (out / CONFIG_FILE).write_text(json.dumps(asdict(self.config), indent=2) + "\n")
        self._bpe.save(str(out / BPE_FILE))

    @classmethod
    def load(cls, directory: str | os.PathLike) -> "FastTokenizer":
        from tokenizers import Tokenizer

        d = Path(directory)
        if not (d / CONFIG_FILE).is_file() or not (d / BPE_FILE).is_file():
            raise FileNotFoundError(f"{d} holds no FAST tokenizer ({CONFIG_FILE} and {BPE_FILE}); train one with "
                                    f"FastTokenizer.train on the dataset's chunks and save it with the checkpoint")
        return cls(FastConfig(**json.loads((d / CONFIG_FILE).read_text())), Tokenizer.from_file(str(d / BPE_FILE)))

    def to_dict(self) -> dict:
        """Settings and merges as one JSON-able dict: how the tokenizer travels inside a checkpoint's
        ``config.json`` (``fast_tokenizer``), so every path that saves or loads a config carries it."""
        return {"config": asdict(self.config), "bpe": json.loads(self._bpe.to_str())}

    @classmethod
    def from_dict(cls, data: dict) -> "FastTokenizer":
        from tokenizers import Tokenizer

        if not isinstance(data, dict) or not {"config", "bpe"} <= set(data):
            raise ValueError("a FAST tokenizer dict has 'config' and 'bpe' (FastTokenizer.to_dict); this one has "
                             f"{sorted(data) if isinstance(data, dict) else type(data).__name__}")
        return cls(FastConfig(**data["config"]), Tokenizer.from_str(json.dumps(data["bpe"])))

    @property
    def vocab_size(self) -> int:
        """Ids in use (alphabet + merges; at most the configured ``vocab_size``)."""
        return int(self._bpe.get_vocab_size())


def round_trip_error(tokenizer: FastTokenizer, chunks: Iterable[np.ndarray]) -> dict[str, float]:
    """Mean absolute reconstruction error, its maximum and the mean ids per chunk over ``chunks``."""
    errors, lengths, worst = [], [], 0.0
    for c in chunks:
        ids = tokenizer.encode(c)
        back, _ = tokenizer.decode(ids)
        e = np.abs(back - np.asarray(c, dtype=np.float64))
        errors.append(float(e.mean()))
        worst = max(worst, float(e.max()))
        lengths.append(len(ids))
    return {"mean_abs_error": float(np.mean(errors)), "max_abs_error": worst, "ids_per_chunk": float(np.mean(lengths))}



# --- FAST ids in the LLM's vocabulary ----------------------------------------------------------------------------


class FastActionIds:
    """A trained :class:`FastTokenizer` mapped into the LLM's vocabulary the way the 256 bins are (SPEC §2): FAST
    id ``f`` is LLM id ``V - 1 - f``, so ids ``V - n .. V - 1`` for ``n`` FAST ids in use, ``V`` the base
    vocabulary (32000 for Llama-2). A chunk's target is ``[FAST ids..., EOS]``; decoding stops at the first id that
    is not a FAST id (EOS, or anything else the model emits).

    It has the interface the data transform, the metrics and the model use of
    :class:`~prismatic.vla.action_tokenizer.ActionTokenizer` (``encode``, ``decode``, ``action_token_begin_idx``,
    ``vocab_size``), except that a chunk's ids are a variable-length list.
    """

    def __init__(self, tokenizer: FastTokenizer, vocab_size: int, reserved: int = 3) -> None:
        self.fast, self.vocab_size = tokenizer, int(vocab_size)
        self.n_ids = tokenizer.vocab_size
        if self.vocab_size - self.n_ids < reserved:
            raise ValueError(f"{self.n_ids} FAST ids do not fit below the LLM's base vocabulary of {self.vocab_size} "
                             f"with its first {reserved} (special) ids kept; train the FAST tokenizer with a smaller "
                             f"vocab_size (--vla.fast_vocab_size)")
        self.incomplete = 0  # decoded sequences that were not a whole chunk (see FastTokenizer.decode)

    @property
    def action_token_begin_idx(self) -> int:
        """Ids strictly greater than this are FAST ids (``V - n - 1``, as the bins' ``V - 257``)."""
        return self.vocab_size - self.n_ids - 1

    @property
    def chunk_shape(self) -> tuple[int, int]:
        return self.fast.config.chunk, self.fast.config.action_dim

    def is_action_token(self, token_ids: np.ndarray) -> np.ndarray:
        token_ids = np.asarray(token_ids)
        return (token_ids > self.action_token_begin_idx) & (token_ids < self.vocab_size)

    def encode(self, chunk: np.ndarray) -> np.ndarray:
        """A normalized chunk ``[K, D]`` -> its LLM ids, 1-D int64 (without the EOS that ends a target)."""
        return self.vocab_size - 1 - np.asarray(self.fast.encode(chunk), dtype=np.int64)

    def decode_one(self, token_ids: Iterable[int]) -> tuple[np.ndarray, bool]:
        """One row of generated LLM ids -> ``(chunk [K, D], complete)``; reading stops at the first non-FAST id."""
        fast_ids = []
        for t in token_ids:
            if not self.is_action_token(int(t)):
                break
            fast_ids.append(self.vocab_size - 1 - int(t))
        chunk, complete = self.fast.decode(fast_ids)
        return np.clip(chunk, -1.0, 1.0), complete and bool(fast_ids)

    def decode(self, token_ids: np.ndarray) -> np.ndarray:
        """Rows of generated ids ``[B, L]`` (or one row ``[L]``) -> normalized chunks ``[B, K, D]`` (``[K, D]``).
        A row that is not a whole chunk decodes to the defined fallback of :meth:`FastTokenizer.decode` and is
        counted in ``incomplete``; this never raises in the control loop."""
        rows = np.asarray(token_ids)
        single = rows.ndim == 1
        chunks = []
        for row in np.atleast_2d(rows):
            chunk, complete = self.decode_one(row)
            self.incomplete += not complete
            chunks.append(chunk)
        out = np.stack(chunks)
        return out[0] if single else out

    # --- travelling in config.json -------------------------------------------------------------------------------

    def to_dict(self) -> dict:
        return self.fast.to_dict()

    @classmethod
    def from_dict(cls, data: dict, vocab_size: int) -> "FastActionIds":
        return cls(FastTokenizer.from_dict(data), vocab_size)
