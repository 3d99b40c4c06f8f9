"""The runner's results table (``OUT/table_<phase>.md``, pasted into docs/results.md): one row per (variant, seed)
record, success per task and mean, minutes, actions per second, and a mean row per variant on several seeds.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Optional, Sequence

from metaworld_experiments.named_variants import NAMED_VARIANTS

from prismatic.eval.metaworld.variants import QuickstartVariant

def _pct(rate: float, stderr: Optional[float] = None) -> str:
    return f"{100 * rate:.0f}%" + (f" ± {100 * stderr:.0f}" if stderr is not None else "")


def _spread(rates: Sequence[float]) -> str:
    """The mean of per-seed rates with their range: ``75% (50-100)``."""
    return f"{100 * sum(rates) / len(rates):.0f}% ({100 * min(rates):.0f}-{100 * max(rates):.0f})"


def _minutes(value: Optional[float]) -> str:
    return "-" if value is None else f"{value:.1f}"


def _row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _mean(records: Sequence[Mapping[str, Any]], get: Callable[[Mapping[str, Any]], float]) -> float:
    return sum(get(r) for r in records) / len(records)


def _end_to_end(results: Mapping[str, Any]) -> Optional[float]:
    """A quick start's end-to-end minutes, or ``None`` when that call resumed its training or reused demonstrations
    or a trained model (its minutes are then only part of a run; records from before the field count as whole)."""
    return results.get("end_to_end_minutes") if results.get("end_to_end_complete", True) else None


def format_table(records: Sequence[Mapping[str, Any]], variants: Mapping[str, QuickstartVariant]) -> str:
    """A Markdown table for ``docs/results.md``: one row per (variant, seed), success per task (± binomial standard
    error) and mean, training minutes (the training loop's), the quick start's end-to-end minutes (``-`` for a call
    that resumed or reused part of its run), and actions per second at batch 1 and 8 (executed actions, one torch
    thread, this machine's CPU); a variant on several seeds gets a row with the seeds' means and, for success, their
    range."""
    tasks = list(dict.fromkeys(t for r in records if r.get("status") == "ok" for t in r["results"]["tasks"]))
    head = ["head", "inputs", "seed", *tasks, "mean", "training (min)", "end to end (min)", "actions/s, batch 1",
            "actions/s, batch 8"]
    lines = [_row(head), "|---" * len(head) + "|"]
    by_variant: dict[str, list[Mapping[str, Any]]] = {}
    for r in records:
        by_variant.setdefault(r["variant"], []).append(r)
    for name, rows in by_variant.items():
        v = variants.get(name) or NAMED_VARIANTS.get(name)
        label = [v.head_label, v.inputs_label] if v is not None else [name, "?"]  # a record of an unnamed variant
        for r in rows:
            if r.get("status") != "ok":
                error = str(r.get("error", "?")).replace("|", "/").splitlines()[0][:80]
                what = f"failed ({r.get('stage', '?')}: {error})" if r.get("status") == "failed" else "pending"
                lines.append(_row([*label, str(r["seed"]), *["-"] * len(tasks), what, "-", "-", "-", "-"]))
                continue
            res, speed = r["results"], r["speed"]["batch"]
            cells = [_pct(res["tasks"][t]["success_rate"], res["tasks"][t]["stderr"]) if t in res["tasks"] else "-"
                     for t in tasks]
            lines.append(_row([*label, str(r["seed"]), *cells,
                               f"**{_pct(res['mean_success_rate'], res['mean_success_stderr'])}**",
                               f"{res['train_minutes']:.1f}", _minutes(_end_to_end(res)),
                               f"{speed['1']['actions_per_s']:.1f}", f"{speed['8']['actions_per_s']:.1f}"]))
        done = [r for r in rows if r.get("status") == "ok"]
        if len(done) > 1:
            cells = [_spread([r["results"]["tasks"][t]["success_rate"] for r in done]) for t in tasks]
            ends = [_end_to_end(r["results"]) for r in done]
            lines.append(_row([*label, f"mean of {len(done)} seeds (range)", *cells,
                               f"**{_spread([r['results']['mean_success_rate'] for r in done])}**",
                               f"{_mean(done, lambda r: r['results']['train_minutes']):.1f}",
                               _minutes(sum(ends) / len(ends) if None not in ends else None),
                               f"{_mean(done, lambda r: r['speed']['batch']['1']['actions_per_s']):.1f}",
                               f"{_mean(done, lambda r: r['speed']['batch']['8']['actions_per_s']):.1f}"]))
    return "\n".join(lines)
