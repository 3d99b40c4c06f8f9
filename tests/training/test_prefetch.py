"""Micro-batches made on a background thread: the same batches in the same order as the trainer's own thread
makes them, and while a checkpoint is saved the dataset reports the stream as of the batches handed out (not the
ones read ahead), so a resume from that state continues exactly."""

from __future__ import annotations

import itertools
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from prismatic.training.prefetch import BatchPrefetcher
from prismatic.vla.action_tokenizer import ActionTokenizer
from prismatic.vla.datasets import PaddedCollatorForActionPrediction, RLDSBatchTransform, RLDSDataset

BATCH = 4


@pytest.fixture(scope="module")
def make_dataset(tmp_path_factory):
    from prismatic.models.backbones.llm.llama2 import TINY_TOKENIZER_DIR, load_tokenizer
    from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets

    data = tmp_path_factory.mktemp("prefetch")
    write_tiny_datasets(data, episodes=4, steps=8, size=32, seed=0)
    tokenizer = load_tokenizer(TINY_TOKENIZER_DIR)

    def image(img) -> torch.Tensor:
        return torch.from_numpy(np.asarray(img, dtype=np.float32) / 255.0).permute(2, 0, 1).contiguous()

    def make() -> tuple[RLDSDataset, PaddedCollatorForActionPrediction]:
        transform = RLDSBatchTransform(ActionTokenizer(tokenizer.vocab_size), tokenizer, image)
        dataset = RLDSDataset(Path(data), "bridge_orig", transform, resize_resolution=(32, 32), shuffle_buffer_size=16,
                              image_aug=True, seed=3, traj_read_threads=1, traj_transform_threads=1,
                              frame_transform_threads=1)
        return dataset, PaddedCollatorForActionPrediction(tokenizer.model_max_length, tokenizer.pad_token_id)

    return make


def loader(dataset, collate):
    return lambda: torch.utils.data.DataLoader(dataset, batch_size=BATCH, collate_fn=collate, num_workers=0)


def same(a: dict, b: dict) -> bool:
    return a["dataset_names"] == b["dataset_names"] and all(
        torch.equal(a[k], b[k]) for k in ("pixel_values", "input_ids", "attention_mask", "labels"))


def test_the_same_batches_and_a_save_sees_the_consumed_position(make_dataset) -> None:
    dataset, collate = make_dataset()
    direct = list(itertools.islice(loader(dataset, collate)(), 6))
    after_three = None

    dataset, collate = make_dataset()
    stream = BatchPrefetcher(loader(dataset, collate), dataset, depth=2)
    got = [next(stream) for _ in range(3)]
    for _ in range(600):  # until the thread has read ahead as far as it may
        if stream._queue.full():
            break
        time.sleep(0.1)
    assert stream._queue.full()
    with stream.consumed_position():  # the thread has read ahead by now; a checkpoint must not see that
        after_three = dataset.state_dict()
        consumed = dataset.consumed()
    got += [next(stream) for _ in range(3)]
    stream.close()
    assert all(same(a, b) for a, b in zip(got, direct))
    assert after_three["samples_yielded"] == 3 * BATCH and sum(consumed.values()) == 3 * BATCH
    assert dataset.state_dict()["samples_yielded"] >= 6 * BATCH  # afterwards it continued where it had read to

    resumed, collate = make_dataset()
    resumed.load_state_dict(after_three)
    tail = list(itertools.islice(loader(resumed, collate)(), 3))
    assert all(same(a, b) for a, b in zip(tail, direct[3:]))


def test_an_error_on_the_thread_reaches_the_trainer_and_the_end_stops_it() -> None:
    class Dataset:
        def state_dict(self) -> dict:
            return {}

    def broken():
        yield {"x": torch.zeros(1)}
        raise ValueError("a bad sample")

    stream = BatchPrefetcher(broken, Dataset())
    assert torch.equal(next(stream)["x"], torch.zeros(1))
    with pytest.raises(ValueError, match="a bad sample"):
        next(stream)
    stream.close()
    assert list(BatchPrefetcher(lambda: iter([{"x": 1}]), Dataset())) == [{"x": 1}]
    assert list(BatchPrefetcher(lambda: iter([{"x": 1}]), Dataset(), threaded=False)) == [{"x": 1}]

