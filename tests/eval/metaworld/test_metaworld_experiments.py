"""The experiment runner with a stand-in quick start (a script that writes results, or fails, or hangs) and a
stand-in timing: finished variants are skipped on a restart, a failed one is recorded and retried, the table
shows both, and the seed protocol and one-settings-per-folder rule hold. (The real quick start runs in
tests/vla_scripts/test_quickstart.py.)"""

from __future__ import annotations

import json
import sys
import textwrap
from pathlib import Path

import pytest

from prismatic.eval.metaworld import experiments
from prismatic.eval.metaworld import variants as variants_module
from prismatic.eval.metaworld.variants import Variant

FAKE_QUICKSTART = textwrap.dedent('''
    import argparse, importlib.util, json, pathlib, sys, time

    # variants.py by its path: importing the prismatic package would cost seconds (transformers)
    spec = importlib.util.spec_from_file_location("variants", VARIANTS_PY)
    variants = sys.modules["variants"] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(variants)
    Variant = variants.Variant

    p = argparse.ArgumentParser()
    for flag in ("--out", "--seed", "--head", "--action-chunk", "--execute-steps", "--tasks"):
        p.add_argument(flag)
    for flag in ("--wrist", "--proprio", "--quick"):
        p.add_argument(flag, action="store_true")
    a = p.parse_args()
    out = pathlib.Path(a.out)
    with open(out.parent / "calls.txt", "a") as f:
        f.write(" ".join(sys.argv[1:]) + "\\n")
    if a.proprio and not a.wrist:
        time.sleep(60)  # hangs: the runner's time-out kills it
    if a.proprio:
        print("boom: no state for you")
        sys.exit(3)
    v = Variant(a.head, int(a.action_chunk), int(a.execute_steps) if a.execute_steps else None, a.wrist)
    tasks = {t: {"success_rate": 0.5, "stderr": 0.1, "episodes": 2} for t in ("window-open-v3", "drawer-open-v3")}
    results = {"variant": v.name, "tasks": tasks, "mean_success_rate": 0.5, "mean_success_stderr": 0.07,
               "train_minutes": 1.5, "checkpoint": str(out / "runs" / v.run_name / "hf"), "seed": int(a.seed)}
    (out / f"results_{v.name}.json").write_text(json.dumps(results))
''')


@pytest.fixture
def fake_quickstart(tmp_path: Path) -> list[str]:
    script = tmp_path / "fake_quickstart.py"
    script.write_text(f"VARIANTS_PY = {variants_module.__file__!r}\n" + FAKE_QUICKSTART)
    return [sys.executable, str(script)]


class _Timing:
    def __init__(self) -> None:
        self.calls: list[tuple[Path, str]] = []

    def __call__(self, checkpoint: Path, variant: Variant) -> dict:
        self.calls.append((checkpoint, variant.name))
        return {"threads": 1, "batch": {"1": {"actions_per_s": 10.0}, "8": {"actions_per_s": 40.0}}}


def _calls(out: Path) -> list[str]:
    path = out / "calls.txt"
    return path.read_text().splitlines() if path.is_file() else []


def test_runs_skips_finished_and_records_a_failure(tmp_path: Path, fake_quickstart: list[str]) -> None:
    out = tmp_path / "exp"
    variants = [Variant(), Variant("l1", 8, 4, wrist=True), Variant(wrist=True, proprio=True)]
    timing = _Timing()
    records = experiments.run_experiments(out, variants, [100], "validation", fake_quickstart, measure=timing,
                                          quickstart_args=["--quick"])
    assert [r["status"] for r in records] == ["ok", "ok", "failed"]
    assert len(_calls(out)) == 3 and all("--quick" in c and "--seed 100" in c for c in _calls(out))
    failed = json.loads((out / "records/metaworld-wrist-proprio_seed100.json").read_text())
    assert failed["stage"] == "quickstart" and failed["error"] == "exit code 3" and "boom" in failed["log_tail"]
    ok = json.loads((out / "records/metaworld-l1-k8-x4-wrist_seed100.json").read_text())
    assert ok["inputs"] == ["primary", "wrist"] and ok["speed"]["batch"]["8"]["actions_per_s"] == 40.0
    assert ok["results"]["checkpoint"].endswith("runs/metaworld-l1-k8-wrist/hf")
    assert [name for _, name in timing.calls] == ["metaworld", "metaworld-l1-k8-x4-wrist"]

    table = (out / "table_validation.md").read_text()
    assert "| head | inputs | seed | window-open-v3 | drawer-open-v3 | mean |" in table
    assert "| l1 K=8, execute 4 | +wrist | 100 | 50% ± 10 | 50% ± 10 | **50% ± 7** | 1.5 | - | 10.0 | 40.0 |" in table
    assert "| tokens K=1 | +wrist +proprio | 100 | - | - | failed (quickstart: exit code 3) |" in table
    assert "FAILED metaworld-wrist-proprio seed 100" in (out / "runner.log").read_text()

    # a restart runs only the failed variant again; a finished quick start without a record is only timed
    (out / "records/metaworld_seed100.json").unlink()
    again = experiments.run_experiments(out, variants, [100], "validation", fake_quickstart, measure=timing,
                                        quickstart_args=["--quick"])
    assert [r["status"] for r in again] == ["ok", "ok", "failed"]
    assert len(_calls(out)) == 4 and "--proprio" in _calls(out)[-1]
    assert [name for _, name in timing.calls[2:]] == ["metaworld"]

    with pytest.raises(ValueError, match="quick-start settings"):  # the folder holds --quick runs
        experiments.run_experiments(out, variants, [100], "validation", fake_quickstart, measure=timing)


def test_a_hanging_variant_is_killed_and_recorded(tmp_path: Path, fake_quickstart: list[str]) -> None:
    out = tmp_path / "exp"
    (record,) = experiments.run_experiments(out, [Variant(proprio=True)], [101], "validation", fake_quickstart,
                                            measure=_Timing(), timeout_s=2)
    assert record["status"] == "failed" and "killed" in record["error"] and record["wall_minutes"] < 0.5


def test_the_seed_protocol() -> None:
    assert len(experiments.validation_grid()) == 6
    assert {v.name for v in experiments.validation_grid()} == {
        "metaworld", "metaworld-wrist", "metaworld-wrist-proprio", "metaworld-l1-k8-x4",
        "metaworld-l1-k8-x4-wrist", "metaworld-l1-k8-x4-wrist-proprio"}
    experiments.check_seeds("test", [0, 1, 2])
    with pytest.raises(ValueError, match="seeds \\[100, 101, 102\\] only"):
        experiments.check_seeds("validation", [0])
    with pytest.raises(ValueError, match="seeds \\[0, 1, 2\\] only"):
        experiments.check_seeds("test", [100])


def test_mean_row_over_seeds() -> None:
    def record(seed: int, rate: float) -> dict:
        return {"variant": "metaworld", "seed": seed, "status": "ok", "speed": {"batch": {"1": {"actions_per_s": 2.0},
                                                                                       "8": {"actions_per_s": 8.0}}},
                "results": {"tasks": {"drawer-open-v3": {"success_rate": rate, "stderr": 0.1}},
                            "mean_success_rate": rate, "mean_success_stderr": 0.1, "train_minutes": 20.0,
                            "end_to_end_minutes": 30.0 + 10 * seed}}

    table = experiments.format_table([record(0, 0.5), record(1, 1.0)], {})
    assert "| tokens K=1 | third-person | 0 | 50% ± 10 | **50% ± 10** | 20.0 | 30.0 | 2.0 | 8.0 |" in table
    assert ("| tokens K=1 | third-person | mean of 2 seeds (range) | 75% (50-100) | **75% (50-100)** | 20.0 | 35.0 | "
            "2.0 | 8.0 |") in table
