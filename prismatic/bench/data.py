"""Throughput and resident memory of the whole training data pipeline (``scripts/bench_data.py``).

The pipeline is the trainer's: ``RLDSDataset`` -> ``RLDSBatchTransform`` (the tiny tokenizer, the real image
processor, naive resize) -> ``PaddedCollatorForActionPrediction`` in a ``DataLoader`` with ``num_workers=0``.
:func:`measure` reads batches from it and reports, every ``every`` batches, frames per second (over the last interval
and overall) and the process's resident memory (VmRSS), so growth over a long run shows. Nothing heavy is imported
until a pipeline is built.

:func:`write_format_twins` writes the same episodes as a LeRobot dataset (``bench_lerobot``: AV1 videos in shared
files, lerobot's defaults) and as RLDS (``bench_rlds``: the LeRobot frames as decoded, PNG), so the two formats can be
measured on identical data; for LeRobot, :func:`measure` also reports the share of the process's CPU time spent
decoding video (and re-encoding the frames as PNG for the pipeline).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any, Iterator, Optional, Sequence, Union

from prismatic.util.rss import peak_rss_bytes, rss_bytes


def rss_mib(field: str = "VmRSS") -> float:
    """Resident set size of this process in MiB; ``field="VmHWM"``: its peak so far (never below the RSS)."""
    return (peak_rss_bytes() if field == "VmHWM" else rss_bytes(field)) / (1 << 20)


def write_format_twins(data_dir: str | Path, *, episodes: int = 16, steps: int = 20, size: Optional[int] = None,
                       video_codec: str = "av1", frame_encoding: str = "png") -> dict[str, Path]:
    """The tiny ``bridge_orig`` episodes as LeRobot ``bench_lerobot`` (``video_codec``, lerobot's defaults) and as
    RLDS ``bench_rlds`` (its decoded frames as PNG: the same pixels), in ``data_dir``; registers both."""
    from prismatic.vla.datasets.convert_formats import lerobot_to_rlds, rlds_to_lerobot
    from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets

    data_dir = Path(data_dir)
    lerobot = data_dir / "bench_lerobot"
    if not (lerobot / "meta/info.json").is_file():
        with tempfile.TemporaryDirectory(prefix="bench_twins_") as tmp:
            write_tiny_datasets(tmp, episodes=episodes, steps=steps, size=size, which=("bridge_orig",))
            rlds_to_lerobot(tmp, "bridge_orig", lerobot, fps=5, video_codec=video_codec, overwrite=True)
    if not (data_dir / "bench_rlds").is_dir():
        lerobot_to_rlds(lerobot, data_dir, "bench_rlds")
    register_format_twins(data_dir, frame_encoding)
    return {"bench_rlds": data_dir / "bench_rlds", "bench_lerobot": lerobot}


def register_format_twins(data_dir: str | Path, frame_encoding: str = "png") -> None:
    """Register ``bench_rlds`` / ``bench_lerobot`` (identity transforms, the scene camera, 7-D actions; the LeRobot
    frames wait in the shuffle buffer as ``frame_encoding``)."""
    from prismatic.vla.datasets.lerobot.config import identity_transform, register_lerobot_dataset
    from prismatic.vla.datasets.oxe.registry import ActionEncoding, StateEncoding, register_dataset

    register_dataset("bench_rlds", {"image_obs_keys": {"primary": "image_0"}, "state_obs_keys": ["state"],
                                    "state_encoding": StateEncoding.NONE, "action_encoding": ActionEncoding.EEF_POS},
                     identity_transform, overwrite=True)
    register_lerobot_dataset("bench_lerobot", root=str(Path(data_dir) / "bench_lerobot"),
                             cameras={"primary": "observation.images.image_0"}, state=["observation.state"],
                             frame_encoding=frame_encoding, overwrite=True)


def build_pipeline(
    data_dir: str | Path,
    mix: Union[str, list[tuple[str, float]]],
    *,
    batch_size: int = 16,
    image_size: int = 224,
    image_aug: bool = False,
    shuffle_buffer: int = 2000,
    threads: int = 4,
    dataset_modules: Sequence[str] = (),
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
        dataset_modules=tuple(dataset_modules),
    )
    seconds = time.perf_counter() - t0
    collator = PaddedCollatorForActionPrediction(tokenizer.model_max_length, tokenizer.pad_token_id)
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, num_workers=0, collate_fn=collator)
    return dataset, loader, seconds


def measure(loader: Any, batches: int, every: int) -> Iterator[dict[str, float]]:
    """Read up to ``batches`` batches; every ``every`` batches (and at the last) yield ``{"batch", "frames",
    "fps_last", "fps_all", "rss_mib", "peak_rss_mib", "decode_share"}`` (frames per second over the last interval
    and since the start; the share of the process's CPU time since the start spent in LeRobot video decoding, 0
    for RLDS data)."""
    from prismatic.vla.datasets.lerobot import video

    start = last = time.perf_counter()
    cpu0, decode0 = sum(os.times()[:2]), video.TOTALS.cpu_seconds
    frames = last_frames = 0
    for i, batch in enumerate(loader, start=1):
        frames += batch["input_ids"].shape[0]
        if i % every == 0 or i == batches:
            now = time.perf_counter()
            cpu = sum(os.times()[:2]) - cpu0
            yield {"batch": i, "frames": frames, "fps_last": (frames - last_frames) / (now - last),
                   "fps_all": frames / (now - start), "rss_mib": (rss := rss_mib()),
                   "peak_rss_mib": max(rss, rss_mib("VmHWM")),
                   "decode_share": (video.TOTALS.cpu_seconds - decode0) / cpu if cpu > 0 else 0.0}
            last, last_frames = now, frames
        if i >= batches:
            break
