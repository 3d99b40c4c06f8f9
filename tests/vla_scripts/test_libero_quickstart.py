"""The LIBERO quick start end to end in the simulator (``--quick``: two tasks, two demonstrations each, 3
training steps, one initial state of 20 steps), and its resume: a second call reuses every stage."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_the_libero_quickstart_runs_every_stage_and_resumes(tmp_path: Path) -> None:
    out = tmp_path / "lq"
    cmd = [sys.executable, str(ROOT / "vla_scripts/libero_quickstart.py"), "--out", str(out), "--quick"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    results = json.loads((out / "results_validation.json").read_text())
    assert results["tasks"] == [0, 1] and results["init_states"] == [0]
    assert results["vla"]["total"]["episodes"] == 2 and results["expert"]["total"]["episodes"] == 2
    assert results["expert"]["total"]["successes"] == 2  # the scripted expert on stored initial state 0
    protocol = results["vla"]["protocol"]
    assert (protocol["camera_size"], protocol["execute_steps"], protocol["wrist"], protocol["max_steps"]) == (
        128, 4, True, 20)
    assert protocol["unnorm_key"] == "libero_object_scripted"
    settings = json.loads((out / "runs" / "libero-object-quick" / "hf" / "policy_settings.json").read_text())
    assert [c["recorded"] for c in settings["cameras"]] == [[128, 128], [128, 128]]  # what the harness renders at
    assert "mean over tasks" in proc.stdout and "scripted expert" in proc.stdout
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert "reusing the demonstrations" in again.stdout and "reusing the trained VLA" in again.stdout
    second = json.loads((out / "results_validation.json").read_text())
    assert second["minutes"]["collect"] is None and second["minutes"]["train"] is None
    assert second["vla"]["tasks"] == results["vla"]["tasks"]
    refused = subprocess.run([*cmd, "--seed", "1"], capture_output=True, text=True, timeout=600)
    assert refused.returncode != 0 and "collected with other settings" in refused.stderr


def test_a_collection_record_of_either_layout_is_reused_and_another_refused(tmp_path: Path) -> None:
    """The settings of ``collection.json`` as written now ({"settings", "collection"}) and as the first version
    wrote it (settings beside the per-task statistics): the same demonstrations are reused, others refused."""
    from prismatic.eval.libero.quickstart import COLLECTION_FILE, collect_once, parse_args

    args = parse_args(["--out", str(tmp_path)])
    settings = {"tasks": list(range(10)), "episodes_per_task": 20, "size": 128, "seed": 0, "action_noise": 0.0}
    stats = {"tasks": {str(t): {"episodes": 20} for t in range(10)}, "minutes": 34.0, "workers": 2,
             **{k: v for k, v in settings.items() if k != "tasks"}}
    for record in ({"settings": settings, "collection": stats}, stats):
        (tmp_path / COLLECTION_FILE).write_text(json.dumps(record))
        assert collect_once(tmp_path, list(range(10)), args) is None  # reused: nothing collected
        with pytest.raises(ValueError, match="collected with other settings"):
            collect_once(tmp_path, list(range(10)), parse_args(["--out", str(tmp_path), "--seed", "1"]))
        with pytest.raises(ValueError, match="collected with other settings"):  # the arm started at rest then
            collect_once(tmp_path, list(range(10)), parse_args(["--out", str(tmp_path), "--arm-start-noise", "0.02"]))


def test_proprio_trains_the_recipe_that_reads_the_robot_state_in_a_run_of_its_own(tmp_path: Path) -> None:
    """``--proprio`` names the registered recipe with the 8-D state (the one whose file is
    configs/tiny/libero-object-proprio.yaml) and its own run folder, so both runs can share one ``--out``."""
    from prismatic.conf.vla import VLAConfig
    from prismatic.eval.libero.quickstart import parse_args, training_command

    plain_dir, plain = training_command(tmp_path / "data", tmp_path / "runs", parse_args([]))
    state_dir, state = training_command(tmp_path / "data", tmp_path / "runs", parse_args(["--proprio"]))
    vla_type = lambda cmd: cmd[cmd.index("--vla.type") + 1]  # noqa: E731
    assert (vla_type(plain), plain_dir.name) == ("tiny+mx-libero-object", "libero-object")
    assert (vla_type(state), state_dir.name) == ("tiny+mx-libero-object-proprio", "libero-object-proprio")
    assert VLAConfig.named(vla_type(state)).proprio_dim == 8 and VLAConfig.named(vla_type(plain)).proprio_dim == 0
    assert "--resume" not in state
    (state_dir / "checkpoints" / "step-250").mkdir(parents=True)  # a half-finished run resumes
    assert training_command(tmp_path / "data", tmp_path / "runs", parse_args(["--proprio"]))[1][-2:] == [
        "--resume", "true"]


def test_bf16_trains_under_autocast_in_a_run_of_its_own(tmp_path: Path) -> None:
    """``--bf16``: the trainer's bf16 autocast flag, a run named ``-bf16`` beside the fp32 one (of either recipe)."""
    from prismatic.eval.libero.quickstart import parse_args, training_command

    run_dir, cmd = training_command(tmp_path / "data", tmp_path / "runs", parse_args(["--bf16", "--proprio"]))
    assert run_dir.name == "libero-object-proprio-bf16"
    assert cmd[cmd.index("--vla.enable_mixed_precision_training") + 1] == "true"
    assert "--vla.enable_mixed_precision_training" not in training_command(tmp_path, tmp_path, parse_args([]))[1]


def test_a_finished_run_of_other_training_steps_is_refused_not_reused(tmp_path: Path) -> None:
    """A finished run is reused only for the training steps it was trained for (the recipe's 3,500 unless
    ``--train-steps`` says otherwise): the run's name does not say, so ``--train-steps`` would silently do nothing."""
    from prismatic.eval.libero.quickstart import parse_args, train_once

    run = tmp_path / "runs" / "libero-object"
    (run / "hf").mkdir(parents=True)
    (run / "hf" / "config.json").write_text("{}")
    (run / "run_config.json").write_text(json.dumps({"vla": {"max_steps": 3500}}))
    assert train_once(tmp_path / "data", tmp_path / "runs", parse_args([])) == (run, None)  # reused
    assert train_once(tmp_path / "data", tmp_path / "runs", parse_args(["--train-steps", "3500"]))[1] is None
    with pytest.raises(ValueError, match="3500 training steps, not the 5000 asked for.*--train-steps 3500"):
        train_once(tmp_path / "data", tmp_path / "runs", parse_args(["--train-steps", "5000"]))
