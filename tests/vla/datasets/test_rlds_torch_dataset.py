"""Torch side: the batch transform's sequence and labels, the padding collator, RLDSDataset and its resume."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from prismatic.vla.prompting import vla_prompt
from prismatic.vla.action_tokenizer import ActionTokenizer
from prismatic.vla.datasets.datasets import (
    IGNORE_INDEX,
    PaddedCollatorForActionPrediction,
    RLDSBatchTransform,
    RLDSDataset,
)

FAST = dict(traj_read_threads=1, traj_transform_threads=1, frame_transform_threads=2)


def _sample(action: np.ndarray, instruction: bytes = b"Pick up the Red block") -> dict[str, Any]:
    rng = np.random.default_rng(0)
    return {
        "observation": {"image_primary": rng.integers(0, 256, (1, 16, 16, 3), dtype=np.uint8)},
        "action": action[None].astype(np.float32),
        "language_instruction": instruction,
        "dataset_name": b"bridge_orig",
    }


def test_batch_transform_builds_prompt_action_tokens_and_labels(
    tiny_tokenizer: Any, simple_image_transform: Any
) -> None:
    at = ActionTokenizer(tiny_tokenizer.vocab_size)
    transform = RLDSBatchTransform(at, tiny_tokenizer, simple_image_transform)
    action = np.array([-1.0, -0.5, 0.0, 0.25, 0.5, 0.9, 1.0])
    out = transform(_sample(action))
    prompt_ids = tiny_tokenizer(vla_prompt("Pick up the Red block")).input_ids
    space_id = tiny_tokenizer.convert_tokens_to_ids("▁")
    expected = prompt_ids + [space_id] + at.encode(action).tolist() + [tiny_tokenizer.eos_token_id]
    assert prompt_ids[0] == tiny_tokenizer.bos_token_id
    assert out["input_ids"].dtype == torch.long and out["input_ids"].tolist() == expected
    labels = out["labels"].tolist()
    assert labels[-8:] == expected[-8:] and all(x == IGNORE_INDEX for x in labels[:-8])
    assert out["dataset_name"] == "bridge_orig"
    assert out["pixel_values"].shape == (3, 16, 16)
    # Without the stop token in the loss, EOS stays in the input but is ignored.
    no_stop = RLDSBatchTransform(at, tiny_tokenizer, simple_image_transform, predict_stop_token=False)(_sample(action))
    assert no_stop["input_ids"].tolist() == expected and no_stop["labels"].tolist()[-1] == IGNORE_INDEX
    # Action chunks (current + future steps) are flattened, all supervised.
    chunk = {**_sample(action), "action": np.stack([action, -action]).astype(np.float32)}
    out_chunk = transform(chunk)
    assert (out_chunk["labels"] != IGNORE_INDEX).sum() == 15


def test_the_prompt_is_tokenized_once_per_instruction(tiny_tokenizer: Any, simple_image_transform: Any) -> None:
    calls = []

    class Counting:
        def __getattr__(self, name: str) -> Any:
            return getattr(tiny_tokenizer, name)

        def __call__(self, text: str) -> Any:
            calls.append(text)
            return tiny_tokenizer(text)

    transform = RLDSBatchTransform(ActionTokenizer(tiny_tokenizer.vocab_size), Counting(), simple_image_transform)
    action = np.zeros(7)
    transform(_sample(action))
    transform.prompt_ids("Pick up the Red block")[0] = -1  # a caller's change to its ids does not reach the cache
    again = transform(_sample(action))["input_ids"].tolist()
    other = transform(_sample(action, b"open the drawer"))["input_ids"].tolist()
    assert len(calls) == 2 and again[0] == tiny_tokenizer.bos_token_id and other != again
    assert again == RLDSBatchTransform(ActionTokenizer(tiny_tokenizer.vocab_size), tiny_tokenizer,
                                       simple_image_transform)(_sample(action))["input_ids"].tolist()


def test_collator_pads_right_and_left(tiny_tokenizer: Any, simple_image_transform: Any) -> None:
    transform = RLDSBatchTransform(ActionTokenizer(tiny_tokenizer.vocab_size), tiny_tokenizer, simple_image_transform)
    a = transform(_sample(np.zeros(7), b"go"))
    b = transform(_sample(np.zeros(7), b"pick up the red block and put it in the drawer"))
    pad = tiny_tokenizer.pad_token_id
    batch = PaddedCollatorForActionPrediction(2048, pad)([a, b])
    la, lb = len(a["input_ids"]), len(b["input_ids"])
    assert batch["input_ids"].shape == (2, lb) and batch["pixel_values"].shape == (2, 3, 16, 16)
    assert batch["input_ids"][0, la:].eq(pad).all() and batch["labels"][0, la:].eq(IGNORE_INDEX).all()
    assert batch["attention_mask"].sum(1).tolist() == [la, lb] and batch["attention_mask"][0, :la].all()
    assert batch["dataset_names"] == ["bridge_orig", "bridge_orig"]
    left = PaddedCollatorForActionPrediction(2048, pad, padding_side="left")([a, b])
    assert left["input_ids"][0, lb - la :].tolist() == a["input_ids"].tolist()
    assert left["attention_mask"][0, : lb - la].sum() == 0
    short = PaddedCollatorForActionPrediction(10, pad)([b])
    assert short["input_ids"].shape == (1, 10)
    with pytest.raises(ValueError):
        PaddedCollatorForActionPrediction(10, pad, padding_side="middle")


def test_rlds_dataset_in_a_dataloader(tiny_data_dir: Path, tiny_tokenizer: Any, simple_image_transform: Any) -> None:
    transform = RLDSBatchTransform(ActionTokenizer(tiny_tokenizer.vocab_size), tiny_tokenizer, simple_image_transform)
    dataset = RLDSDataset(
        tiny_data_dir,
        "bridge_orig",
        transform,
        resize_resolution=(32, 32),
        shuffle_buffer_size=20,
        image_aug=True,
        **FAST,
    )
    assert len(dataset) == 64 and set(dataset.dataset_statistics) == {"bridge_orig"}
    collator = PaddedCollatorForActionPrediction(tiny_tokenizer.model_max_length, tiny_tokenizer.pad_token_id)
    loader = torch.utils.data.DataLoader(dataset, batch_size=4, num_workers=0, collate_fn=collator)
    batches = list(itertools.islice(loader, 3))
    assert batches[0]["pixel_values"].shape == (4, 3, 32, 32)
    assert batches[0]["dataset_names"] == ["bridge_orig"] * 4
    assert ((batches[0]["labels"] != IGNORE_INDEX).sum(1) == 8).all()
    assert dataset.samples_yielded == 12


def test_two_views_and_the_state_reach_the_batch(tiny_data_dir: Path, tiny_tokenizer: Any,
                                                 simple_image_transform: Any) -> None:
    """``image_keys`` stacks the views along channels (primary first); ``use_proprio`` adds the normalized state."""
    transform = RLDSBatchTransform(ActionTokenizer(tiny_tokenizer.vocab_size), tiny_tokenizer, simple_image_transform,
                                   image_keys=("image_primary", "image_secondary"), use_proprio=True)
    dataset = RLDSDataset(tiny_data_dir, "bridge_orig", None, resize_resolution=(32, 32), shuffle_buffer_size=20,
                          camera_views=("primary", "secondary"), **FAST)
    raw = next(iter(dataset))
    out = transform(raw)
    assert out["pixel_values"].shape == (6, 32, 32)
    torch.testing.assert_close(out["pixel_values"][:3], simple_image_transform(raw["observation"]["image_primary"][-1]))
    # the tiny Bridge writes image_1 as the mirrored scene: the second view is the first one flipped
    torch.testing.assert_close(out["pixel_values"][3:], out["pixel_values"][:3].flip(-1))
    proprio = raw["observation"]["proprio"][-1]
    assert out["proprio"].shape == (8,) and np.abs(proprio).max() <= 1.0  # bounds_q99-normalized
    np.testing.assert_array_equal(out["proprio"].numpy(), proprio)
    collator = PaddedCollatorForActionPrediction(tiny_tokenizer.model_max_length, tiny_tokenizer.pad_token_id)
    batch = collator([out, out])
    assert batch["pixel_values"].shape == (2, 6, 32, 32) and batch["proprio"].shape == (2, 8)


def test_resume_gives_the_same_samples_as_an_uninterrupted_stream(mix_data_dir: Path) -> None:
    kwargs = dict(
        data_root_dir=mix_data_dir,
        data_mix=[("tiny_mix_a", 1.0), ("tiny_mix_b", 1.0)],
        batch_transform=None,
        resize_resolution=(16, 16),
        shuffle_buffer_size=32,
        image_aug=True,
        seed=5,
        **FAST,
    )
    interrupted = RLDSDataset(**kwargs)
    stream = iter(interrupted)
    head = list(itertools.islice(stream, 25))
    state = interrupted.state_dict()  # saved with a checkpoint after 25 samples ...
    assert state["samples_yielded"] == 25
    full = head + list(itertools.islice(stream, 35))  # ... while the uninterrupted run goes on

    resumed = RLDSDataset(**kwargs)
    resumed.load_state_dict(state)
    tail = list(itertools.islice(iter(resumed), 35))
    assert len(tail) == 35
    for a, b in zip(tail, full[25:]):
        assert a["dataset_name"] == b["dataset_name"]
        np.testing.assert_array_equal(a["action"], b["action"])
        np.testing.assert_array_equal(a["observation"]["proprio"], b["observation"]["proprio"])
        np.testing.assert_array_equal(a["observation"]["image_primary"], b["observation"]["image_primary"])
    assert resumed.state_dict()["samples_yielded"] == 60

    other_seed = RLDSDataset(**{**kwargs, "seed": 6})
    with pytest.raises(ValueError, match="seed=5 vs 6"):
        other_seed.load_state_dict(state)
