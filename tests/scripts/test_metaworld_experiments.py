"""The experiment runner with a stand-in quick start (a script that writes results, or fails, or hangs) and a
stand-in timing: finished variants are skipped on a restart, a failed one is recorded and retried, the table
shows both, and the seed protocol and one-settings-per-folder rule hold. (The real quick start runs in
tests/vla_scripts/test_quickstart.py; its named variants in test_metaworld_named_variants.py.)"""

from __future__ import annotations

import json
import sys
import textwrap
from pathlib import Path

import pytest

from script_packages import load_script_module

from prismatic.eval.metaworld import variants as variants_module
from prismatic.eval.metaworld.variants import QuickstartVariant

experiments = load_script_module("metaworld_experiments", "runner")
SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"

FAKE_QUICKSTART = textwrap.dedent('''
    import argparse, importlib.util, json, os, pathlib, sys, time

    # variants.py by its path: importing the prismatic package would cost seconds (transformers)
    spec = importlib.util.spec_from_file_location("variants", VARIANTS_PY)
    variants = sys.modules["variants"] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(variants)
    QuickstartVariant = variants.QuickstartVariant

    p = argparse.ArgumentParser()
    for flag in ("--out", "--seed", "--head", "--action-chunk", "--execute-steps", "--tasks", "--train-seed"):
        p.add_argument(flag)
    for flag in ("--wrist", "--proprio"):
        p.add_argument(flag, action=argparse.BooleanOptionalAction, default=False)
    p.add_argument("--quick", action="store_true")
    a = p.parse_args()
    out = pathlib.Path(a.out)
    v = QuickstartVariant(a.head, int(a.action_chunk), int(a.execute_steps) if a.execute_steps else None, a.wrist, a.proprio,
                train_seed=int(a.train_seed) if a.train_seed else None)
    with open(out.parent / "calls.txt", "a") as f:
        f.write(" ".join(sys.argv[1:]) + "\\n")
    if os.environ.get("FAKE_BARRIER"):  # concurrency check: a barrier, not a clock (process start-up varies)
        barrier, peers = os.environ["FAKE_BARRIER"].rsplit(":", 1)
        (pathlib.Path(barrier) / f"{a.seed}_{v.name}").touch()
        deadline = time.time() + 60  # runs made one after another would each wait here alone, then report 1
        while len(list(pathlib.Path(barrier).iterdir())) < int(peers) and time.time() < deadline:
            time.sleep(0.05)
        seen = len(list(pathlib.Path(barrier).iterdir()))
        (out / f"ran_{v.name}.json").write_text(json.dumps([seen, os.environ.get("OMP_NUM_THREADS")]))
    if os.environ.get("FAKE_SLEEP"):
        time.sleep(float(os.environ["FAKE_SLEEP"]))
    if a.proprio and not a.wrist:
        time.sleep(60)  # hangs: the runner's time-out kills it
    if a.proprio:
        print("boom: no state for you")
        sys.exit(3)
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

    def __call__(self, checkpoint: Path, variant: QuickstartVariant) -> dict:
        self.calls.append((checkpoint, variant.name))
        return {"threads": 1, "batch": {"1": {"actions_per_s": 10.0}, "8": {"actions_per_s": 40.0}}}


def _calls(out: Path) -> list[str]:
    path = out / "calls.txt"
    return path.read_text().splitlines() if path.is_file() else []


def test_runs_skips_finished_and_records_a_failure(tmp_path: Path, fake_quickstart: list[str]) -> None:
    out = tmp_path / "exp"
    variants = [QuickstartVariant(), QuickstartVariant("l1", 8, 4, wrist=True), QuickstartVariant(wrist=True, proprio=True)]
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
    (record,) = experiments.run_experiments(out, [QuickstartVariant(proprio=True)], [101], "validation", fake_quickstart,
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

    # a call that resumed its training (or reused data) ran only part of a quick start: no end-to-end minutes
    partial = record(1, 1.0)
    partial["results"]["end_to_end_complete"] = False
    table = experiments.format_table([record(0, 0.5), partial], {})
    assert "| tokens K=1 | third-person | 1 | 100% ± 10 | **100% ± 10** | 20.0 | - | 2.0 | 8.0 |" in table
    assert "| **75% (50-100)** | 20.0 | - | 2.0 | 8.0 |" in table


def test_seeds_run_at_once_with_a_share_of_the_cores_each(tmp_path: Path, fake_quickstart: list[str],
                                                          monkeypatch) -> None:
    (tmp_path / "barrier").mkdir()
    monkeypatch.setenv("FAKE_BARRIER", f"{tmp_path / 'barrier'}:3")
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(experiments.os, "cpu_count", lambda: 6)
    out = tmp_path / "exp"
    records = experiments.run_experiments(out, [QuickstartVariant(wrist=True)], [0, 1, 2], "test", fake_quickstart,
                                          measure=_Timing(), jobs=3)
    assert [(r["seed"], r["status"], r["torch_threads"]) for r in records] == [(0, "ok", "2"), (1, "ok", "2"),
                                                                               (2, "ok", "2")]
    spans = [json.loads((out / f"seed{s}" / "ran_metaworld-wrist.json").read_text()) for s in (0, 1, 2)]
    assert spans == [[3, "2"]] * 3  # each run met the other two at the barrier: all three ran at once
    assert "mean of 3 seeds (range)" in (out / "table_test.md").read_text()
    with pytest.raises(ValueError, match="jobs"):
        experiments.run_experiments(out, [QuickstartVariant()], [0], "test", fake_quickstart, measure=_Timing(), jobs=0)


def test_a_seeds_variants_run_side_by_side(tmp_path: Path, fake_quickstart: list[str], monkeypatch) -> None:
    """Three trainer seeds of one recipe on one goal seed run at once (the quick start collects under a lock,
    tests/vla_scripts/test_quickstart.py); a variant given twice runs once."""
    (tmp_path / "barrier").mkdir()
    monkeypatch.setenv("FAKE_BARRIER", f"{tmp_path / 'barrier'}:3")
    out = tmp_path / "exp"
    runs = [QuickstartVariant("l1", 8, 4, wrist=True, train_seed=s) for s in (8, 9, 10)]
    records = experiments.run_experiments(out, [*runs, runs[1]], [102], "validation", fake_quickstart,
                                          measure=_Timing(), jobs=3)
    assert [(r["variant"], r["status"]) for r in records] == [(v.name, "ok") for v in runs]
    assert [v.name for v in runs] == [f"metaworld-l1-k8-x4-wrist-ts{s}" for s in (8, 9, 10)]
    assert sorted(call.split("--train-seed ")[1].split()[0] for call in _calls(out)) == ["10", "8", "9"]
    spans = [json.loads((out / "seed102" / f"ran_{v.name}.json").read_text()) for v in runs]
    assert [seen for seen, _ in spans] == [3, 3, 3]  # all three at once
    assert "trainer seed 9" in (out / "table_validation.md").read_text()


def test_stopping_a_parallel_runner_takes_every_running_quick_start_down(tmp_path: Path,
                                                                         fake_quickstart: list[str]) -> None:
    import os
    import signal
    import subprocess
    import time

    out = tmp_path / "exp"
    runner = textwrap.dedent(f"""
        import sys
        from metaworld_experiments import runner as experiments  # found in the cwd, scripts/
        from prismatic.eval.metaworld.variants import QuickstartVariant
        experiments.run_experiments({str(out)!r}, [QuickstartVariant()], [0, 1], "test", {fake_quickstart!r},
                                    measure=lambda c, v: {{}}, jobs=2)
    """)
    children = ["pgrep", "-f", f"fake_quickstart.py --out {out}"]
    proc = subprocess.Popen([sys.executable, "-c", runner], env={**os.environ, "FAKE_SLEEP": "120"}, cwd=SCRIPTS)
    try:
        deadline = time.time() + 120
        while len(_calls(out)) < 2 and time.time() < deadline:  # both quick starts have started
            time.sleep(0.2)
        assert len(subprocess.run(children, capture_output=True, text=True).stdout.split()) == 2
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) != 0
        time.sleep(0.5)
        assert subprocess.run(children, capture_output=True).returncode == 1  # none left
    finally:
        proc.kill()
        subprocess.run(["pkill", "-f", f"fake_quickstart.py --out {out}"])
