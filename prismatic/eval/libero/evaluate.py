"""A LIBERO suite evaluation: tasks x trials episodes of any :class:`~prismatic.eval.libero.policy.LiberoPolicy`,
resumable, with per-episode records, a summary, optional MP4 rollouts and wandb logging.

As the release: the global seed is 7 (Python, NumPy, and torch when loaded), each task gets one environment
(built and seeded once, with the protocol's camera size), episode ``i`` of a task starts from its initial state
``i`` (``init_states`` picks other ones: a validation / test split of the stored states). The output folder holds
``protocol.json`` (the resolved settings; a resume with other settings is refused), ``episodes.jsonl`` (one line
per finished episode) and ``summary.json``; ``videos/`` with ``video=True``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import random
import sys
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from prismatic.eval.libero.policy import EvalProtocol, LiberoPolicy
from prismatic.eval.libero.results import EPISODES_FILE, EpisodeLog, summarize
from prismatic.eval.libero.rollout import EpisodeResult, run_episode
from prismatic.eval.libero.suites import LiberoSuite, make_env
from prismatic.util.jsonable import write_json_atomic
from prismatic.util.progress import progress_bar

RELEASE_SEED = 7
PROTOCOL_FILE = "protocol.json"
SUMMARY_FILE = "summary.json"
VIDEO_FPS = 30


def seed_everything(seed: int = RELEASE_SEED) -> None:
    """The release's ``set_seed_everywhere``: Python, NumPy, torch (only if already imported), hash seed."""
    random.seed(seed)
    np.random.seed(seed)
    os.environ["PYTHONHASHSEED"] = str(seed)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.manual_seed(seed)


def parse_tasks(spec: Optional[str | Sequence[int]], n_tasks: int) -> list[int]:
    """Task indices from ``None`` (all), a list, or a string like ``"0,3,5-7"``; out-of-range ones raise."""
    if spec is None or spec == "" or spec == "all":
        return list(range(n_tasks))
    if isinstance(spec, str):
        out: list[int] = []
        for part in spec.split(","):
            try:
                if "-" in part:
                    lo, hi = part.split("-")
                    out.extend(range(int(lo), int(hi) + 1))
                else:
                    out.append(int(part))
            except ValueError:
                raise ValueError(f"tasks must look like '0,3,5-7' or 'all', got {spec!r}") from None
    else:
        out = [int(t) for t in spec]
    bad = [t for t in out if not 0 <= t < n_tasks]
    if bad:
        raise ValueError(f"tasks {bad} are outside the suite's tasks 0..{n_tasks - 1}")
    return list(dict.fromkeys(out))


def _check_protocol(out_dir: Path, protocol: EvalProtocol) -> None:
    """Write ``protocol.json``, or refuse to resume an evaluation that ran with other settings."""
    path = out_dir / PROTOCOL_FILE
    now = protocol.to_dict()
    if path.exists() and (out_dir / EPISODES_FILE).exists():
        # a field added since that evaluation ran had its default then (camera_size: the release's 256)
        defaults = {f.name: f.default for f in dataclasses.fields(EvalProtocol)
                    if f.default is not dataclasses.MISSING}
        before = {**defaults, **json.loads(path.read_text())}
        diff = {k: (before.get(k), v) for k, v in now.items() if before.get(k) != v}
        if diff:
            listed = "; ".join(f"{k}: was {a!r}, now {b!r}" for k, (a, b) in diff.items())
            raise ValueError(f"{out_dir} holds an evaluation run with other settings ({listed}); use another --out "
                             f"or the same settings to resume it")
    write_json_atomic(path, now)


def _write_video(path: Path, frames: list[np.ndarray]) -> None:
    import imageio.v3 as iio

    path.parent.mkdir(parents=True, exist_ok=True)
    if frames:
        iio.imwrite(path, np.stack(frames), plugin="pyav", fps=VIDEO_FPS, codec="libx264")


def evaluate_suite(
    policy: LiberoPolicy,
    protocol: EvalProtocol,
    out_dir: str | os.PathLike,
    tasks: Optional[str | Sequence[int]] = None,
    trials: int = 50,
    video: bool = False,
    wandb_run: Any = None,
    progress: bool = True,
    env_factory: Optional[Callable[..., Any]] = None,
    on_episode: Optional[Callable[[dict[str, Any], EpisodeResult], None]] = None,
    init_states: Optional[Sequence[int]] = None,
) -> dict[str, Any]:
    """Run the episodes of ``tasks`` x ``trials`` not yet in ``out_dir/episodes.jsonl``, then summarize them all.

    ``protocol`` comes from :func:`~prismatic.eval.libero.policy.resolve_protocol`. ``init_states``: the stored
    initial states to run, instead of the first ``trials`` (e.g. ``range(10, 20)``, a test split beside a validation
    split ``range(10)``). ``env_factory(task)``: the environments (default: :func:`make_env` at the protocol's camera
    size). Returns the summary (also written to ``summary.json``) with the protocol under ``"protocol"``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    suite = LiberoSuite(protocol.suite)
    task_ids = parse_tasks(tasks, suite.n_tasks)
    if init_states is not None:
        inits = list(dict.fromkeys(int(i) for i in init_states))
        if not inits or min(inits) < 0:
            raise ValueError(f"init_states must be non-empty indices >= 0, got {list(init_states)}")
        trials = max(inits) + 1  # the check below: every task must hold that many stored states
    else:
        if trials < 1:
            raise ValueError(f"trials must be >= 1, got {trials}")
        inits = list(range(trials))
    _check_protocol(out, protocol)
    log = EpisodeLog(out / EPISODES_FILE)
    seed_everything(RELEASE_SEED)
    todo = {t: [i for i in inits if (t, i) not in log] for t in task_ids}
    total, left = len(task_ids) * len(inits), sum(len(v) for v in todo.values())
    bar = progress_bar(total=total, initial=total - left, desc=f"libero {protocol.suite}", unit="ep",
                       disable=not progress)
    try:
        for task_id, pending in todo.items():
            if not pending:
                continue
            task = suite.task(task_id)
            if trials > task.n_init_states:
                asked = f"trials must be at most that, got {trials}" if init_states is None else \
                    f"init_states must be below that, got {max(inits)}"
                raise ValueError(f"task {task_id} of {suite.name} has {task.n_init_states} initial states; {asked}")
            env = env_factory(task) if env_factory is not None else make_env(task, protocol.camera_size)
            try:
                for init in pending:
                    result = run_episode(env, task, init, policy, protocol, record_video=video)
                    record = {"suite": suite.name, "task": task_id, "instruction": task.instruction,
                              "init_state": init, "success": result.success, "steps": result.steps,
                              "queries": result.queries, "seconds": round(result.seconds, 3),
                              "sim_seconds": round(result.sim_seconds, 3),
                              "prepare_seconds": round(result.prepare_seconds, 3),
                              "policy_seconds": round(result.policy_seconds, 3)}
                    if result.moved:
                        record["moved"] = result.moved
                    if result.error:
                        record["error"] = result.error
                    if video:
                        name = f"task{task_id:02d}_init{init:02d}_{'success' if result.success else 'failure'}.mp4"
                        _write_video(out / "videos" / name, result.frames)
                        record["video"] = f"videos/{name}"
                    log.append(record)
                    if on_episode is not None:
                        on_episode(record, result)
                    wins = sum(bool(r["success"]) for r in log.records.values())
                    bar.set_postfix(success=f"{wins}/{len(log.records)}")  # before update: its line shows it
                    bar.update(1)
            finally:
                env.close()
    finally:
        bar.close()
    wanted = set(inits)
    chosen = [r for k, r in log.records.items() if k[0] in task_ids and k[1] in wanted]
    summary = summarize(chosen)
    summary["protocol"] = protocol.to_dict()
    write_json_atomic(out / SUMMARY_FILE, summary)
    if wandb_run is not None:
        metrics = {f"success_rate/{e['instruction']}": e["success_rate"] for e in summary["tasks"].values()}
        metrics["success_rate/total"] = summary["total"]["success_rate"]
        metrics["num_episodes/total"] = summary["total"]["episodes"]
        wandb_run.log(metrics)
    return summary
