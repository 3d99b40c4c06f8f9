#!/usr/bin/env python
"""Read batches through the whole training data pipeline and print throughput and resident memory.

    python scripts/bench_data.py [--data-dir DIR] [--mix bridge_orig] [--batches 300] [--every 25]
                                 [--batch-size 16] [--image-aug] [--shuffle-buffer 2000] [--threads 4]

Without ``--data-dir`` the tiny ``bridge_orig`` / ``fractal20220817_data`` datasets of ``make_tiny_rlds.py``
(real image shapes) are written to a temporary folder first. The pipeline is the trainer's: ``RLDSDataset`` ->
``RLDSBatchTransform`` (the tiny tokenizer, the real image processor at 224 px) -> ``PaddedCollatorForActionPrediction``
in a ``DataLoader`` with ``num_workers=0``. Every ``--every`` batches it prints frames per second (over the last
interval and overall) and the process's resident memory (VmRSS), so growth over a long run shows.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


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


def _load_make_tiny():
    spec = importlib.util.spec_from_file_location("make_tiny_rlds", Path(__file__).with_name("make_tiny_rlds.py"))
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main(argv: Optional[list[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data-dir", default=None, help="RLDS data_dir (default: write tiny datasets to a temp dir)")
    parser.add_argument("--mix", default=None, help="mixture or dataset name (default: both tiny datasets, 1:1)")
    parser.add_argument("--batches", type=int, default=300)
    parser.add_argument("--every", type=int, default=25)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--image-size", type=int, default=224)
    parser.add_argument("--image-aug", action="store_true")
    parser.add_argument("--shuffle-buffer", type=int, default=2000)
    parser.add_argument("--threads", type=int, default=4, help="tf.data threads per stage")
    parser.add_argument(
        "--torch-threads", type=int, default=1,
        help="torch intra-op threads; the per-sample image transform runs in the main process next to tf.data's "
        "threads, and with more than one thread OpenMP spin-waits on a busy CPU (20x slower per image here)",
    )
    parser.add_argument("--tiny-episodes", type=int, default=16)
    parser.add_argument("--tiny-steps", type=int, default=20)
    args = parser.parse_args(argv)

    import torch

    torch.set_num_threads(args.torch_threads)
    from prismatic.models.processing_prismatic import PrismaticImageProcessor
    from prismatic.models.backbones.llm.llama2 import TINY_TOKENIZER_DIR, load_tokenizer
    from prismatic.vla.action_tokenizer import ActionTokenizer
    from prismatic.vla.datasets.datasets import PaddedCollatorForActionPrediction, RLDSBatchTransform, RLDSDataset

    tmp = None
    data_dir = args.data_dir
    if data_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="bench_data_")
        data_dir = tmp.name
        t0 = time.perf_counter()
        _load_make_tiny().write_tiny_datasets(data_dir, episodes=args.tiny_episodes, steps=args.tiny_steps)
        print(f"wrote tiny datasets ({args.tiny_episodes} x {args.tiny_steps}) in {time.perf_counter() - t0:.1f}s")
    mix = args.mix or [("bridge_orig", 1.0), ("fractal20220817_data", 1.0)]

    tokenizer = load_tokenizer(TINY_TOKENIZER_DIR)
    processor = PrismaticImageProcessor(
        image_resize_strategy="resize-naive", input_sizes=[[3, args.image_size, args.image_size]]
    )
    transform = RLDSBatchTransform(ActionTokenizer(tokenizer.vocab_size), tokenizer, processor.transform)
    t0 = time.perf_counter()
    dataset = RLDSDataset(
        data_dir,
        mix,
        transform,
        resize_resolution=(args.image_size, args.image_size),
        shuffle_buffer_size=args.shuffle_buffer,
        image_aug=args.image_aug,
        statistics_cache_dir=Path(tempfile.gettempdir()) / "bench_data_stats",
        traj_read_threads=args.threads,
        traj_transform_threads=args.threads,
        frame_transform_threads=args.threads,
    )
    print(f"built the pipeline in {time.perf_counter() - t0:.1f}s; sampling weights {dataset.sample_weights}")
    collator = PaddedCollatorForActionPrediction(tokenizer.model_max_length, tokenizer.pad_token_id)
    loader = torch.utils.data.DataLoader(dataset, batch_size=args.batch_size, num_workers=0, collate_fn=collator)

    print(f"torch threads {torch.get_num_threads()}, tf.data threads per stage {args.threads}, batch {args.batch_size}")
    print(f"{'batch':>7} {'frames':>8} {'frames/s (last)':>16} {'frames/s (all)':>15} {'RSS MiB':>9}")
    start = last = time.perf_counter()
    frames = last_frames = 0
    for i, batch in enumerate(loader, start=1):
        frames += batch["input_ids"].shape[0]
        if i % args.every == 0 or i == args.batches:
            now = time.perf_counter()
            print(
                f"{i:>7} {frames:>8} {(frames - last_frames) / (now - last):>16.1f} {frames / (now - start):>15.1f} "
                f"{rss_mib():>9.1f}",
                flush=True,
            )
            last, last_frames = now, frames
        if i >= args.batches:
            break
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
