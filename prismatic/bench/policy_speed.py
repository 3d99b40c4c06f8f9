"""Actions per second of a trained checkpoint as the evaluation calls it: :class:`~prismatic.serving.policy.Policy`
``predict`` on uint8 frames (preprocessing, the wrist view and the state included), at a few batch sizes.

Unlike :mod:`prismatic.bench.inference` (random weights, synthetic token ids, no preprocessing), this times the
whole call a robot or the evaluation harness makes, on the model it will use. Inputs are random 128 px frames
(Meta-World's size), a fixed instruction and, for models that take them, a wrist frame and a zero state. The
timing runs on the CPU with ``threads`` torch threads (default 1: a number that other jobs on the machine disturb
least and that does not depend on the core count); each batch size gets ``warmup`` untimed calls, then the
median of ``iters`` timed ones (:func:`~prismatic.bench.inference.median_seconds`).

``actions_per_s`` counts the actions executed per second, ``batch * executed_per_query / seconds``, where
``executed_per_query`` is what the harness executes of each answer (1 for a single-step model, ``execute_steps``
or ``K`` for a chunked one); ``queries_per_s`` is ``batch / seconds``.

:func:`measure_in_subprocess` runs it in a fresh ``python -m prismatic.bench.policy_speed`` process, so the thread
setting and the loaded model stay out of the caller.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np


def measure_policy_speed(
    checkpoint: str | os.PathLike,
    *,
    batch_sizes: Sequence[int] = (1, 8),
    iters: int = 5,
    warmup: int = 2,
    threads: int = 1,
    executed_per_query: Optional[int] = None,
    image_size: int = 128,
    instruction: str = "open the drawer",
    seed: int = 0,
) -> dict[str, Any]:
    """Time ``Policy.predict`` on ``checkpoint`` (fp32, CPU) at each batch size; see the module docstring.

    ``executed_per_query`` defaults to the model's chunk length K. Returns ``{"threads", "action_chunk",
    "executed_per_query", "inputs", "batch": {b: {"seconds", "queries_per_s", "actions_per_s"}}}``.
    """
    import torch

    previous_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return _measure(checkpoint, batch_sizes, iters, warmup, threads, executed_per_query, image_size, instruction,
                        seed)
    finally:
        torch.set_num_threads(previous_threads)


def _measure(checkpoint: str | os.PathLike, batch_sizes: Sequence[int], iters: int, warmup: int, threads: int,
             executed_per_query: Optional[int], image_size: int, instruction: str, seed: int) -> dict[str, Any]:
    import torch

    from prismatic.bench.inference import median_seconds
    from prismatic.models.checkpoint import load_checkpoint
    from prismatic.serving.policy import Policy

    model, processor = load_checkpoint(checkpoint, dtype=torch.float32, device=torch.device("cpu"))
    policy = Policy(model.eval(), processor)
    executed = executed_per_query or policy.action_chunk
    rng = np.random.default_rng(seed)
    n = max(batch_sizes)
    frames = [rng.integers(0, 256, (image_size, image_size, 3), dtype=np.uint8) for _ in range(n)]
    wrists = [rng.integers(0, 256, (image_size, image_size, 3), dtype=np.uint8) for _ in range(n)]
    states = np.zeros((n, policy.proprio_dim))
    key = policy.unnorm_keys[0]

    def call(b: int) -> Any:
        return policy.predict(frames[:b], [instruction] * b, key,
                              wrist_images=wrists[:b] if policy.num_images > 1 else None,
                              proprios=states[:b] if policy.proprio_dim else None)

    seconds = median_seconds([lambda b=b: call(b) for b in batch_sizes], iters, warmup, torch.device("cpu"))
    return {
        "threads": threads,
        "action_chunk": policy.action_chunk,
        "executed_per_query": executed,
        "inputs": sorted(policy.inputs),
        "batch": {str(b): {"seconds": t, "queries_per_s": b / t, "actions_per_s": b * executed / t}
                  for b, t in zip(batch_sizes, seconds)},
    }


def measure_in_subprocess(checkpoint: str | os.PathLike, timeout: float = 900, **kwargs: Any) -> dict[str, Any]:
    """:func:`measure_policy_speed` in a fresh process (``OMP_NUM_THREADS`` = ``threads`` there too)."""
    job = {"checkpoint": str(Path(checkpoint)), **kwargs}
    threads = str(kwargs.get("threads", 1))
    env = {**os.environ, "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads, "TOKENIZERS_PARALLELISM": "false"}
    out = subprocess.run([sys.executable, "-m", "prismatic.bench.policy_speed", json.dumps(job)], capture_output=True,
                         text=True, env=env, timeout=timeout)
    if out.returncode != 0:
        raise RuntimeError(f"measuring {checkpoint} failed (exit code {out.returncode}):\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


if __name__ == "__main__":  # the subprocess of measure_in_subprocess: python -m prismatic.bench.policy_speed '{...}'
    job = json.loads(sys.argv[1])
    print(json.dumps(measure_policy_speed(job.pop("checkpoint"), **job)))
