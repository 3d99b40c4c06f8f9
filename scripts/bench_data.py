#!/usr/bin/env python
"""Read batches through the whole training data pipeline and print throughput and resident memory.

    python scripts/bench_data.py [--data-dir DIR] [--mix bridge_orig] [--batches 300] [--every 25]
                                 [--batch-size 16] [--image-aug] [--shuffle-buffer 2000] [--threads 4]
                                 [--format rlds|lerobot] [--frame-encoding png|bmp] [--dataset-modules M ...]

Without ``--data-dir`` the tiny ``bridge_orig`` / ``fractal20220817_data`` datasets of ``make_tiny_rlds.py``
(real image shapes) are written to a temporary folder first. The pipeline is the trainer's: ``RLDSDataset`` ->
``RLDSBatchTransform`` (the tiny tokenizer, the real image processor at 224 px) -> ``PaddedCollatorForActionPrediction``
in a ``DataLoader`` with ``num_workers=0``. Every ``--every`` batches it prints frames per second (over the last
interval and overall) and the process's resident memory (VmRSS, and its peak), so growth over a long run shows.

``--format lerobot`` / ``--format rlds`` measure the same episodes (the tiny ``bridge_orig`` ones at real image
shapes) as a LeRobot dataset with AV1 videos in shared files (lerobot's defaults) and as RLDS (those frames as
PNG), written to ``--data-dir`` (or a temporary folder) on the first run; for LeRobot the table adds the share of
the process's CPU time spent decoding video. The measurement itself: :mod:`prismatic.bench.data`.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from typing import Optional

from prismatic.bench.data import build_pipeline, measure, write_format_twins
from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets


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
    parser.add_argument("--format", choices=("rlds", "lerobot"), default=None,
                        help="measure the same episodes as RLDS (bench_rlds) or LeRobot (bench_lerobot, AV1)")
    parser.add_argument("--frame-encoding", choices=("png", "bmp"), default="png",
                        help="--format lerobot: how decoded frames wait in the shuffle buffer")
    parser.add_argument("--dataset-modules", nargs="*", default=[], help="modules that register datasets / mixtures")
    args = parser.parse_args(argv)

    import torch

    torch.set_num_threads(args.torch_threads)
    tmp = None
    data_dir = args.data_dir
    if args.format is not None:
        if data_dir is None:
            tmp = tempfile.TemporaryDirectory(prefix="bench_data_")
            data_dir = tmp.name
        t0 = time.perf_counter()
        write_format_twins(data_dir, episodes=args.tiny_episodes, steps=args.tiny_steps,
                           frame_encoding=args.frame_encoding)
        print(f"twins ready in {data_dir} ({time.perf_counter() - t0:.1f}s)")
        args.mix = args.mix or f"bench_{args.format}"
    elif data_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="bench_data_")
        data_dir = tmp.name
        t0 = time.perf_counter()
        write_tiny_datasets(data_dir, episodes=args.tiny_episodes, steps=args.tiny_steps)
        print(f"wrote tiny datasets ({args.tiny_episodes} x {args.tiny_steps}) in {time.perf_counter() - t0:.1f}s")
    mix = args.mix or [("bridge_orig", 1.0), ("fractal20220817_data", 1.0)]

    dataset, loader, build_s = build_pipeline(
        data_dir, mix, batch_size=args.batch_size, image_size=args.image_size, image_aug=args.image_aug,
        shuffle_buffer=args.shuffle_buffer, threads=args.threads, dataset_modules=args.dataset_modules,
    )
    print(f"built the pipeline in {build_s:.1f}s; sampling weights {dataset.sample_weights}")
    print(f"torch threads {torch.get_num_threads()}, tf.data threads per stage {args.threads}, batch {args.batch_size}")
    print(f"{'batch':>7} {'frames':>8} {'frames/s (last)':>16} {'frames/s (all)':>15} {'RSS MiB':>9} "
          f"{'peak MiB':>9} {'decode %':>9}")
    for row in measure(loader, args.batches, args.every):
        print(f"{row['batch']:>7} {row['frames']:>8} {row['fps_last']:>16.1f} {row['fps_all']:>15.1f} "
              f"{row['rss_mib']:>9.1f} {row['peak_rss_mib']:>9.1f} {100 * row['decode_share']:>9.1f}", flush=True)
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
