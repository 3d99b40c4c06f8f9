"""What a quick start reports: the baselines on the same held-out goals (cached per folder) and the results record
``OUT/results_<variant>.json`` (its schema, one function), read by the experiment runner and docs/results.md.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Optional

from prismatic.eval.metaworld.variants import QuickstartVariant


def baselines(out: Path, tasks: list[str], episodes: int, max_steps: Optional[int], seed: int) -> dict[str, Any]:
    """The scripted expert's and a random policy's results on the held-out goals, reused from ``OUT/baselines.json``
    when it was written for the same tasks, episodes, step limit and seed (they do not depend on the VLA)."""
    from prismatic.eval.metaworld.evaluate import evaluate
    from prismatic.eval.metaworld.experts import ExpertPolicy, RandomPolicy
    from prismatic.util.jsonable import write_json_atomic

    key = {"tasks": tasks, "episodes": episodes, "max_steps": max_steps, "seed": seed}
    path = out / "baselines.json"
    if path.is_file():
        cached = json.loads(path.read_text())
        if cached.get("key") == key:
            print("[4/4] baselines: reusing the scripted expert's and the random policy's results on these goals")
            return cached["results"]
    print("[4/4] baselines: the scripted expert and a random policy")
    results = {"expert": evaluate(ExpertPolicy(), tasks, episodes, max_steps, seed=seed, progress=False),
               "random": evaluate(RandomPolicy(seed), tasks, episodes, max_steps, seed=seed, progress=False)}
    write_json_atomic(path, {"key": key, "results": results})  # variants of this seed may run beside this one
    return results


def results_record(*, variant: QuickstartVariant, vla: Mapping[str, Any], base: Mapping[str, Any], seed: int,
                   train_minutes: float, train_wall_minutes: Optional[float], collect_minutes: Optional[float],
                   training: str, policy: str, center_crop: Optional[bool], checkpoint: Path,
                   settings: Mapping[str, Any]) -> dict[str, Any]:
    """The results record of one quick start, without ``end_to_end_minutes`` (the caller adds it last, when the
    call's minutes are known). ``vla`` and ``base`` are :func:`~prismatic.eval.metaworld.evaluate.evaluate`'s
    results for the VLA and for each baseline; ``training`` is what the training stage did (``trained``,
    ``resumed`` or ``reused``); ``settings`` are the quick start's data and evaluation settings."""
    return {
        "variant": variant.name,
        "tasks": {t: {"success_rate": r["success_rate"], "stderr": r["stderr"], "episodes": r["episodes"],
                      "mean_episode_length": r["mean_episode_length"], "videos": r["videos"]}
                  for t, r in vla["tasks"].items()},
        "mean_success_rate": vla["mean_success_rate"],
        "mean_success_stderr": vla["mean_success_stderr"],
        "seed": seed,
        # the training loop's minutes (logged step times; the same for a resumed or reused run), the training
        # process's wall minutes in this call (start-up, statistics and export included; None when reused), the
        # demonstrations' minutes (None when reused) and this whole call's
        "train_minutes": train_minutes,
        "train_wall_minutes": train_wall_minutes,
        "collect_minutes": collect_minutes,
        "training": training,
        # whether end_to_end_minutes is a whole quick start's (demonstrations collected, trained from step 0) rather
        # than the part of one that a resumed or reusing call ran
        "end_to_end_complete": collect_minutes is not None and training == "trained",
        "baselines": {name: {"mean_success_rate": r["mean_success_rate"],
                             "tasks": {t: e["success_rate"] for t, e in r["tasks"].items()}}
                      for name, r in base.items()},
        "policy": policy,
        "head": variant.head,
        "action_chunk": variant.chunk,
        "execute_steps": variant.execute_steps,
        "inputs": variant.inputs,
        "image_aug": variant.image_aug,
        "center_crop": center_crop,  # how the frames were cropped at evaluation (None: a server that does not say)
        "checkpoint": str(checkpoint),
        "settings": dict(settings),
    }
