"""The quick start's demonstrations: collected once per output folder, under a lock, and reused only when they are
the ones asked for (the same seed, the same count per task, the same action noise).

Variants of one seed run side by side by the experiment runner share ``OUT/data``: the first to take the lock
collects, the others wait for it and then reuse what it wrote. ``DATA_DIR/collection.json`` records what was
collected, so a folder of other demonstrations is refused rather than silently trained on under the wrong name.
"""

from __future__ import annotations

import fcntl
import json
import time
from pathlib import Path
from typing import Any, Mapping, Optional


def collect_demonstrations(data_dir: Path, tasks: list[str], episodes_per_task: int | Mapping[str, int],
                           seed: int, action_noise: float = 0.0) -> Optional[float]:
    """Collect the demonstrations unless this version of them is there; returns the minutes spent (``None``: reused).

    Holds ``DATA_DIR/.collection.lock`` throughout, so quick starts of several variants started at once on one
    ``--out`` (the experiment runner's jobs) collect once: the others wait, then reuse what the first wrote.
    """
    data_dir.mkdir(parents=True, exist_ok=True)
    with open(data_dir / ".collection.lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"[1/4] waiting for another quick start that is collecting into {data_dir}")
            fcntl.flock(lock, fcntl.LOCK_EX)
        return _collect_demonstrations(data_dir, tasks, episodes_per_task, seed, action_noise)


def _collect_demonstrations(data_dir: Path, tasks: list[str], episodes_per_task: int | Mapping[str, int],
                            seed: int, action_noise: float = 0.0) -> Optional[float]:
    """:func:`collect_demonstrations` under its lock.

    ``DATA_DIR/collection.json`` records the seed, the count per task and, when not 0, the action noise; reusing
    demonstrations of another seed, other counts or another noise is refused (data collected before that file
    existed is checked by its total). An older version (1.0.0: no wrist frames) is left in place, untouched and no
    longer read: the pipeline reads the newest version in ``metaworld_mt/``, and the new one holds the same episodes
    plus the wrist frames.
    """
    from prismatic.eval.metaworld.collect import episode_counts
    from prismatic.eval.metaworld.dataset import DATASET_NAME, DATASET_VERSION
    from prismatic.vla.datasets.rlds.reader import load_builder

    counts = episode_counts(tasks, episodes_per_task)
    asked: dict[str, Any] = {"seed": seed, "episodes": counts}
    if action_noise:  # absent for plain rollouts, so the records written before the option still match
        asked["action_noise"] = action_noise
    record = data_dir / "collection.json"
    dataset_dir = data_dir / DATASET_NAME
    info = dataset_dir / DATASET_VERSION / "dataset_info.json"
    if info.is_file():
        fix = f"Use another --out, or delete {data_dir} to collect them again."
        if record.is_file():
            held = json.loads(record.read_text())
            if held != asked:
                raise SystemExit(f"{dataset_dir / DATASET_VERSION} holds the demonstrations of {held}, not the "
                                 f"{asked} asked for: training on them would mislabel the run. {fix}")
        elif action_noise:
            raise SystemExit(f"{dataset_dir / DATASET_VERSION} holds demonstrations without a record of how they were "
                             f"collected, so not known to have --action-noise {action_noise}. {fix}")
        else:
            builder = load_builder(f"{DATASET_NAME}:{DATASET_VERSION}", data_dir)
            held = sum(split.num_examples for split in builder.info.splits.values())
            if held != sum(counts.values()):
                raise SystemExit(f"{dataset_dir / DATASET_VERSION} holds {held} demonstrations, not the "
                                 f"{describe_counts(counts)} asked for: training on them would mislabel the run. "
                                 f"{fix}")
        print(f"[1/4] reusing the demonstrations in {dataset_dir / DATASET_VERSION}")
        return None
    old = sorted(path.parent.name for path in dataset_dir.glob("*/dataset_info.json"))
    if old:
        print(f"[1/4] {dataset_dir} holds version {', '.join(old)} of the demonstrations, written before version "
              f"{DATASET_VERSION} added the wrist camera: collecting {DATASET_VERSION} beside it (the old version is "
              f"kept but no longer read; delete {dataset_dir / old[0]} to free the space). Runs already trained "
              f"in {data_dir.parent / 'runs'} are reused as they are: the primary frames, states and actions of "
              f"the two versions are the same.")
    noise = f" (executed with action noise of std {action_noise})" if action_noise else ""
    print(f"[1/4] collecting {describe_counts(counts)} expert demonstrations{noise}: {', '.join(tasks)}")
    from prismatic.eval.metaworld.collect import collect

    start = time.perf_counter()
    collect(data_dir, tasks, counts, seed=seed, action_noise=action_noise)
    record.write_text(json.dumps(asked, indent=2) + "\n")
    return (time.perf_counter() - start) / 60


def describe_counts(counts: Mapping[str, int]) -> str:
    """``4 per task x 3 tasks`` when every task has as many demonstrations, else each task's count."""
    values = set(counts.values())
    if len(values) == 1:
        return f"{values.pop()} per task x {len(counts)} tasks"
    return ", ".join(f"{n} {task}" for task, n in counts.items())
