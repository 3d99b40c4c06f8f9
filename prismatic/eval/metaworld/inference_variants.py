"""Closed-loop Meta-World success of one trained checkpoint under several ways of running it: precision per part
(``fp32``, ``bf16``, ``bf16/fp32`` = bf16 towers before an fp32 LLM, ``w8a8`` = int8 linear layers) and eager or
compiled decoding, each on the same held-out goals. This is the agreement that matters for a faster inference path
(issue 14: success within 5 points of fp32), where token agreement on random weights only checks the plumbing.

Command line: ``scripts/eval_inference_variants.py``. The variant names are those of the stage benchmark
(:class:`prismatic.models.precision.PrecisionVariant`). Every variant loads the checkpoint afresh in fp32 and then
casts, so no variant inherits another's rounding.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

from prismatic.models.precision import PrecisionVariant


def evaluate_inference_variants(checkpoint: str | Path, variants: Sequence[str], tasks: Sequence[str],
                                episodes_per_task: int, seed: int, *, execute_steps: Optional[int] = None,
                                ensemble: bool = False,
                                max_steps: Optional[int] = None, unnorm_key: Optional[str] = None,
                                center_crop: Optional[bool] = None, json_path: Optional[str | Path] = None,
                                device: str = "auto", log: Callable[[str], Any] = print) -> list[dict[str, Any]]:
    """One row per variant: ``variant``, ``mean_success_rate``, ``mean_success_stderr``, ``tasks`` (rate per task),
    ``returns`` (each episode's return, per task: where success ties, these still show whether two variants drove
    the arm alike), ``eval_seconds`` (the closed-loop episodes) and ``warmup_seconds`` (a compiled variant compiles
    here). With ``json_path`` the rows so far are written there after every variant, so a run stopped during a
    long compiled variant keeps the finished ones. ``center_crop`` / ``execute_steps`` override the checkpoint's
    policy settings (None: its own); ``ensemble`` averages overlapping chunks (``ChunkBuffer``). ``device`` "auto"
    runs on the GPU when there is one, except the CPU-only ``w8a8`` variants."""
    from prismatic.eval.metaworld.evaluate import evaluate
    from prismatic.eval.policies import InProcessPolicy
    from prismatic.models.checkpoint import load_checkpoint
    from prismatic.models.precision import set_precision

    parsed = [PrecisionVariant.parse(v) for v in variants]  # every name is checked before the first long evaluation
    rows = []
    for variant in parsed:
        model, processor = load_checkpoint(checkpoint, device=variant_device(variant, device))
        set_precision(model, vision=variant.vision, llm=variant.llm)
        policy = InProcessPolicy(model, processor, unnorm_key=unnorm_key, center_crop=center_crop,
                                 compile=variant.compiled)
        warmup = policy.warmup()  # in this thread, like every prediction of the evaluation
        start = time.perf_counter()
        result = evaluate(policy, tasks, episodes_per_task, max_steps, seed=seed, progress=False,
                          execute_steps=execute_steps, ensemble=ensemble)
        eval_seconds = time.perf_counter() - start
        rows.append({"variant": variant.name, "mean_success_rate": result["mean_success_rate"],
                     "mean_success_stderr": result["mean_success_stderr"],
                     "tasks": {t: r["success_rate"] for t, r in result["tasks"].items()},
                     "returns": {t: [e["return"] for e in r["per_episode"]] for t, r in result["tasks"].items()},
                     "eval_seconds": eval_seconds, "warmup_seconds": warmup})
        log(f"# {variant.name}: mean success {result['mean_success_rate']:.0%}")
        if json_path is not None:
            Path(json_path).write_text(json.dumps(rows, indent=2) + "\n")
    return rows


def variant_device(variant: PrecisionVariant, device: str = "auto") -> str:
    """Where ``variant`` runs: ``device``, or for "auto" CUDA when available (w8a8's int8 kernels are the CPU's)."""
    if device != "auto":
        return device
    import torch

    from prismatic.models.precision import W8A8

    return "cuda" if torch.cuda.is_available() and W8A8 not in (variant.vision, variant.llm) else "cpu"


def format_variants_table(rows: Sequence[dict[str, Any]]) -> str:
    """A Markdown table: success per task and mean for each variant, and its difference to the first row."""
    tasks = list(rows[0]["tasks"])
    ref = rows[0]["mean_success_rate"]
    lines = ["| variant | " + " | ".join(tasks) + f" | mean | vs {rows[0]['variant']} (points) | eval s | warm-up s |",
             "|---" * (len(tasks) + 5) + "|"]
    for r in rows:
        cells = [f"{100 * r['tasks'][t]:.0f}%" for t in tasks]
        lines.append(f"| {r['variant']} | " + " | ".join(cells) + f" | **{100 * r['mean_success_rate']:.0f}% ± "
                     f"{100 * r['mean_success_stderr']:.0f}** | {100 * (r['mean_success_rate'] - ref):+.0f} | "
                     f"{r['eval_seconds']:.0f} | {r['warmup_seconds']:.0f} |")
    return "\n".join(lines)
