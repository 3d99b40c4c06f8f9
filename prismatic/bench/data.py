"""Throughput and resident memory of the whole training data pipeline (``scripts/bench_data.py``).

The pipeline is the trainer's: ``RLDSDataset`` -> ``RLDSBatchTransform`` (the tiny tokenizer, the real image
processor, naive resize) -> ``PaddedCollatorForActionPrediction`` in a ``DataLoader`` with ``num_workers=0``.
:func:`measure` reads batches from it and reports, every ``every`` batches, frames per second (over the last interval
and overall) and the process's resident memory (VmRSS), so growth over a long run shows. Nothing heavy is imported
until a pipeline is built.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any, Iterator, Union


def rss_mib() -> float:
    """Resident set size of this process in MiB (``/proc/self/status``; psutil elsewhere)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import psutil

    return psutil.Process().memory_info().rss / (1 << 20)


def build_pipeline(
    data_dir: str | Path,
    mix: Union[str, list[tuple[str, float]]],
    *,
    batch_size: int = 16,
    image_size: int = 224,
    image_aug: bool = False,
    shuffle_buffer: int = 2000,
    threads: int = 4,
) -> tuple[Any, Any, float]:
    """The trainer's pipeline over ``data_dir``'s ``mix`` (``threads`` tf.data threads per stage); returns the
    ``RLDSDataset``, the ``DataLoader`` over it and the seconds that building the dataset took."""
    import torch

    from prismatic.models.backbones.llm.llama2 import TINY_TOKENIZER_DIR, load_tokenizer
    from prismatic.models.processing_prismatic import PrismaticImageProcessor
    from prismatic.vla.action_tokenizer import ActionTokenizer
    from prismatic.vla.datasets.datasets import PaddedCollatorForActionPrediction, RLDSBatchTransform, RLDSDataset

    tokenizer = load_tokenizer(TINY_TOKENIZER_DIR)
    processor = PrismaticImageProcessor(image_resize_strategy="resize-naive", input_sizes=[[3, image_size, image_size]])
    transform = RLDSBatchTransform(ActionTokenizer(tokenizer.vocab_size), tokenizer, processor.transform)
    t0 = time.perf_counter()
    dataset = RLDSDataset(
        data_dir,
        mix,
        transform,
        resize_resolution=(image_size, image_size),
        shuffle_buffer_size=shuffle_buffer,
        image_aug=image_aug,
        statistics_cache_dir=Path(tempfile.gettempdir()) / "bench_data_stats",
        traj_read_threads=threads,
        traj_transform_threads=threads,
        frame_transform_threads=threads,
    )
    seconds = time.perf_counter() - t0
    collator = PaddedCollatorForActionPrediction(tokenizer.model_max_length, tokenizer.pad_token_id)
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, num_workers=0, collate_fn=collator)
    return dataset, loader, seconds


def measure(loader: Any, batches: int, every: int) -> Iterator[dict[str, float]]:
    """Read up to ``batches`` batches; every ``every`` batches (and at the last) yield ``{"batch", "frames",
    "fps_last", "fps_all", "rss_mib"}`` (frames per second over the last interval and since the start)."""
    start = last = time.perf_counter()
    frames = last_frames = 0
    for i, batch in enumerate(loader, start=1):
        frames += batch["input_ids"].shape[0]
        if i % every == 0 or i == batches:
            now = time.perf_counter()
            yield {"batch": i, "frames": frames, "fps_last": (frames - last_frames) / (now - last),
                   "fps_all": frames / (now - start), "rss_mib": rss_mib()}
            last, last_frames = now, frames
        if i >= batches:
            break
