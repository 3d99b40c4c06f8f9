"""The evaluation's records: an append-only ``episodes.jsonl`` keyed by (task, initial state), written one whole
line at a time, so that a killed evaluation resumes where it stopped and never counts an episode twice; and the
per-task / per-suite success with 95 % Wilson score intervals.
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from pathlib import Path
from typing import Any, Iterable, Mapping

from prismatic.util.jsonable import to_jsonable

EPISODES_FILE = "episodes.jsonl"
Z_95 = 1.959963984540054
#: an object displaced less than this (metres) in an episode counts as not moved (objects settle by millimetres)
MOVED_THRESHOLD = 0.02


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95 % by default); ``(0, 1)`` for no trials. Unlike the
    normal approximation it stays inside [0, 1] and is not empty at 0 or n successes out of 50."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


class EpisodeLog:
    """``episodes.jsonl`` of one evaluation: one JSON object per finished episode, each with ``task`` (index) and
    ``init_state``. Each line goes out in one ``write`` of an ``O_APPEND`` file and is fsynced, so a kill leaves at
    most one partial last line, which :meth:`load` drops (and truncates away before the next append). A key read
    twice (two evaluations appending to one file) counts once, the first record winning."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.records: dict[tuple[int, int], dict[str, Any]] = {}
        self.load()

    def load(self) -> None:
        self.records = {}
        if not self.path.exists():
            return
        data = self.path.read_bytes()
        good = data.rfind(b"\n") + 1  # everything after the last newline is a line cut short by a kill
        if good < len(data):
            with open(self.path, "r+b") as f:
                f.truncate(good)
        for number, line in enumerate(data[:good].splitlines(), 1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
                key = (int(record["task"]), int(record["init_state"]))
            except (ValueError, KeyError, TypeError) as exc:
                raise ValueError(f"{self.path}:{number} is not an episode record ({exc}); move the file away to "
                                 f"start over") from None
            self.records.setdefault(key, record)

    def __contains__(self, key: tuple[int, int]) -> bool:
        return key in self.records

    def append(self, record: Mapping[str, Any]) -> None:
        key = (int(record["task"]), int(record["init_state"]))
        if key in self.records:
            raise ValueError(f"episode {key} is already recorded in {self.path}")
        line = (json.dumps(to_jsonable(dict(record)), sort_keys=True) + "\n").encode()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line)
            os.fsync(fd)
        finally:
            os.close(fd)
        self.records[key] = dict(record)


def moved_most(record: Mapping[str, Any], threshold: float = MOVED_THRESHOLD) -> str:
    """The object an episode moved most (its record's ``moved``), or ``"nothing"`` if none moved ``threshold``."""
    moved = record.get("moved") or {}
    name = max(moved, key=moved.get, default=None)
    return name if name is not None and moved[name] >= threshold else "nothing"


def summarize(records: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Per-task and overall success (count, rate, 95 % Wilson interval), mean policy steps and seconds; per task,
    where the records say which objects moved, the object each miss moved most (``misses_moved_most``: name ->
    misses, ``nothing`` when no object moved 2 cm), which tells a wrong object carried from a failed grasp."""
    by_task: dict[int, list[Mapping[str, Any]]] = {}
    for record in records:
        by_task.setdefault(int(record["task"]), []).append(record)

    def entry(rows: list[Mapping[str, Any]]) -> dict[str, Any]:
        n, wins = len(rows), sum(bool(r["success"]) for r in rows)
        low, high = wilson_interval(wins, n)
        return {"episodes": n, "successes": wins, "success_rate": wins / n if n else float("nan"),
                "wilson_95": [low, high], "mean_steps": sum(r["steps"] for r in rows) / n if n else 0.0,
                "seconds": sum(r["seconds"] for r in rows)}

    def misses(rows: list[Mapping[str, Any]]) -> dict[str, Any]:
        counts = Counter(moved_most(r) for r in rows if not r["success"] and "moved" in r)
        return {"misses_moved_most": dict(counts.most_common())} if counts else {}

    tasks = {str(k): {"instruction": rows[0].get("instruction", ""), **entry(rows), **misses(rows)}
             for k, rows in sorted(by_task.items())}
    everything = [r for rows in by_task.values() for r in rows]
    return {"tasks": tasks, "total": entry(everything)}


def format_misses(entry: Mapping[str, Any]) -> str:
    """``bowl_1 x3, nothing x1``: a task entry's misses by the object each moved most ('' when not recorded)."""
    return ", ".join(f"{name} x{n}" for name, n in entry.get("misses_moved_most", {}).items())


def format_summary(summary: Mapping[str, Any], suite: str) -> str:
    """A plain-text table: one row per task, then the suite, success with its 95 % Wilson interval, and the
    object each task's misses moved most."""

    def row(label: str, e: Mapping[str, Any]) -> str:
        low, high = e["wilson_95"]
        misses = format_misses(e)
        return (f"{label:<64.64} {e['successes']:>4}/{e['episodes']:<4} {100 * e['success_rate']:6.1f} %  "
                f"[{100 * low:5.1f}, {100 * high:5.1f}]" + (f"  {misses}" if misses else ""))

    lines = [f"{'task':<64} {'success':>9} {'rate':>8}  95 % Wilson  misses: the object moved most"]
    lines += [row(f"{k}: {e['instruction']}", e) for k, e in summary["tasks"].items()]
    lines.append(row(f"{suite} (all tasks)", summary["total"]))
    return "\n".join(lines)
