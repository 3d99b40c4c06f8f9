"""The Meta-World runner's command line hands its quick-start settings to every run (scripts/run_metaworld_experiments.py)."""

from __future__ import annotations

from repo_scripts import load_script
from script_packages import load_script_package


def load_runner():
    load_script_package("metaworld_experiments")  # the script imports it as its sibling
    return load_script("scripts/run_metaworld_experiments.py")


def test_train_steps_and_tasks_reach_every_quick_start(tmp_path, monkeypatch) -> None:
    runner = load_runner()
    seen = {}

    def fake_run(out, variants, seeds, phase, quickstart_args, timeout_s, jobs):
        seen.update(variants=[v.name for v in variants], seeds=seeds, phase=phase, args=quickstart_args, jobs=jobs)
        (out / f"table_{phase}.md").write_text("table\n")
        return [{"status": "ok"}]

    monkeypatch.setattr(runner, "run_experiments", fake_run)
    tmp_path.mkdir(exist_ok=True)
    code = runner.main(["--phase", "validation", "--variant", "metaworld", "--seeds", "100,101,102", "--train-steps",
                        "3000", "--tasks", "drawer-open-v3", "--episodes-per-task", "200", "--jobs", "3",
                        "--task-episodes", "drawer-open-v3=250", "--action-noise", "0.3", "--out", str(tmp_path)])
    assert code == 0
    assert seen == {"variants": ["metaworld"], "seeds": [100, 101, 102], "phase": "validation",
                    "args": ["--tasks", "drawer-open-v3", "--train-steps", "3000", "--episodes-per-task", "200",
                             "--task-episodes", "drawer-open-v3=250", "--action-noise", "0.3"],
                    "jobs": 3}
    runner.main(["--phase", "test", "--variant", "metaworld", "--out", str(tmp_path)])
    assert seen["args"] == [] and seen["seeds"] == [0, 1, 2]
