"""The trainer's CUDA path of making micro-batches on a background thread (prismatic/training/prefetch.py), forced on
the CPU: the same losses as the trainer's own thread, and an exact resume from a checkpoint saved while the thread
had read ahead."""

from __future__ import annotations

from pathlib import Path

from prismatic.training.prefetch import BatchPrefetcher


def test_the_trainer_on_the_background_thread_matches_its_own_thread_and_resumes_exactly(tmp_path, monkeypatch) -> None:
    """The CUDA path's prefetching forced on the CPU: the same losses as the trainer's own thread, and a run saved
    at step 3 (the thread having read ahead) resumes to the same step 6 bit for bit."""
    import dataclasses
    import json

    from prismatic.conf.vla import VLAConfig
    from prismatic.training import train as train_module
    from prismatic.training.train import TrainConfig, train
    from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets

    write_tiny_datasets(tmp_path / "data", episodes=6, steps=8, size=64, seed=0)

    def cfg(run_id: str, steps: int, **kw) -> TrainConfig:
        vla = dataclasses.replace(VLAConfig.named("tiny+mx-tiny-bridge"), max_steps=steps)
        return TrainConfig(vla=vla, data_root_dir=tmp_path / "data", run_root_dir=tmp_path / "runs", run_id=run_id,
                           wandb=False, data_threads=1, save_interval=3, export_at_end=False, **kw)

    def losses(run: Path) -> list[float]:
        return [json.loads(line)["loss"] for line in (run / "metrics.jsonl").read_text().splitlines()]

    own_thread = losses(train(cfg("own-thread", 6)))
    made = []

    def threaded_prefetcher(*args, **kwargs) -> BatchPrefetcher:
        made.append(BatchPrefetcher(*args, **{**kwargs, "threaded": True}))
        return made[-1]

    monkeypatch.setattr(train_module, "BatchPrefetcher", threaded_prefetcher)
    threaded = losses(train(cfg("threaded", 6)))
    train(cfg("resumed", 3))
    resumed = losses(train(cfg("resumed", 6, resume=True)))
    assert len(made) == 3 and all(m._thread is not None for m in made)
    assert threaded == own_thread and resumed == own_thread, (own_thread, threaded, resumed)
