"""The quick start's plumbing, as CI runs it: collect, train a few steps, export, evaluate two episodes per task
through the policy server and PolicyClient. (The success rate is measured in docs/results.md, not here.)"""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow  # 77 s; the default run keeps the in-process quick starts below
def test_quickstart_quick_through_the_server(tmp_path) -> None:
    out = tmp_path / "qs"
    cmd = [sys.executable, str(ROOT / "vla_scripts/quickstart.py"), "--out", str(out), "--quick", "--serve",
           "--tasks", "reach-v3,drawer-open-v3"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    results = json.loads((out / "results.json").read_text())
    assert results == json.loads((out / "results_metaworld-tokens-parallel-k8-x4-wrist.json").read_text())
    assert set(results["tasks"]) == {"reach-v3", "drawer-open-v3"}
    assert all(r["episodes"] == 2 and 0.0 <= r["success_rate"] <= 1.0 for r in results["tasks"].values())
    assert 0.0 <= results["mean_success_rate"] <= 1.0 and results["train_minutes"] > 0
    assert results["policy"].startswith("policy server") and results["center_crop"] is False
    assert results["baselines"]["random"]["mean_success_rate"] <= results["baselines"]["expert"]["mean_success_rate"]
    # the default variant: the parallel token head on 8-step chunks, 4 executed per query, with the wrist camera
    assert (results["head"], results["action_chunk"], results["execute_steps"]) == ("tokens-parallel", 8, 4)
    assert results["inputs"] == ["primary", "wrist"]
    config = json.loads((out / "runs/metaworld-tokens-parallel-k8-wrist/hf/config.json").read_text())
    assert (config["action_head"], config["action_chunk"], config["num_images_in_input"]) == ("tokens-parallel", 8, 2)
    assert (out / "training_curves_metaworld-tokens-parallel-k8-wrist.png").stat().st_size > 0
    assert list((out / "videos/metaworld-tokens-parallel-k8-x4-wrist").glob("*.gif"))
    assert "| **mean** |" in proc.stdout


@pytest.mark.slow
def test_quickstart_quick_with_a_chunked_l1_head(tmp_path) -> None:
    """The same plumbing with the l1 head on 4-step chunks, 2 executed open-loop per query, in-process, at a peak
    learning rate of 5e-4, trainer seed 3 and batch 16 (in the run's name and its recorded config)."""
    out = tmp_path / "qs"
    cmd = [sys.executable, str(ROOT / "vla_scripts/quickstart.py"), "--out", str(out), "--quick", "--tasks",
           "drawer-open-v3", "--head", "l1", "--action-chunk", "4", "--execute-steps", "2", "--no-wrist",
           "--learning-rate", "5e-4", "--train-seed", "3", "--batch-size", "16"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    results = json.loads((out / "results.json").read_text())
    assert (results["head"], results["action_chunk"], results["execute_steps"]) == ("l1", 4, 2)
    assert results == json.loads((out / "results_metaworld-l1-k4-x2-b16-lr0.0005-ts3.json").read_text())
    run_config = json.loads((out / "runs/metaworld-l1-k4-b16-lr0.0005-ts3/run_config.json").read_text())
    assert run_config["vla"]["learning_rate"] == 5e-4  # the peak asked for reached the trainer
    assert run_config["seed"] == 3  # and so did the trainer's seed and the batch
    assert (run_config["vla"]["global_batch_size"], run_config["vla"]["max_steps"]) == (16, 3)  # --quick's 3 steps
    config = json.loads((out / "runs/metaworld-l1-k4-b16-lr0.0005-ts3/hf/config.json").read_text())
    assert (config["action_head"], config["action_chunk"], config["action_dim"]) == ("l1", 4, 4)
    assert results["tasks"]["drawer-open-v3"]["episodes"] == 2


@pytest.mark.slow
def test_quickstart_quick_with_the_wrist_camera_and_the_state(tmp_path) -> None:
    """The token head with --wrist --proprio: the model is trained on two views and the 4-D state, evaluated with
    both, and the variant writes its own results file beside results.json, with its inputs, seed and minutes."""
    out = tmp_path / "qs"
    cmd = [sys.executable, str(ROOT / "vla_scripts/quickstart.py"), "--out", str(out), "--quick", "--tasks",
           "drawer-open-v3", "--head", "tokens", "--action-chunk", "1", "--wrist", "--proprio", "--seed", "100"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    results = json.loads((out / "results_metaworld-wrist-proprio.json").read_text())
    assert results == json.loads((out / "results.json").read_text())
    assert results["inputs"] == ["primary", "wrist", "proprio"] and results["seed"] == 100
    assert results["train_minutes"] > 0 and results["end_to_end_minutes"] > results["train_wall_minutes"] > 0
    assert results["training"] == "trained" and results["end_to_end_complete"] is True
    config = json.loads((out / "runs/metaworld-wrist-proprio/hf/config.json").read_text())
    assert (config["num_images_in_input"], config["proprio_dim"]) == (2, 4)
    assert (out / "data/metaworld_mt/1.1.0").is_dir() and results["tasks"]["drawer-open-v3"]["episodes"] == 2

    # an interrupted run (checkpoints, no export) resumes from its last checkpoint
    shutil.rmtree(out / "runs/metaworld-wrist-proprio/hf")
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert "--resume true" in again.stdout and "reusing the demonstrations" in again.stdout
    assert "reusing the scripted expert's" in again.stdout  # the baselines on the same goals
    resumed = json.loads((out / "results_metaworld-wrist-proprio.json").read_text())
    assert resumed["training"] == "resumed" and resumed["end_to_end_complete"] is False  # only part of a run
    assert "(this call only: demonstrations reused, training resumed)" in again.stdout


@pytest.mark.slow
def test_quickstart_quick_with_image_augmentation_through_the_server(tmp_path) -> None:
    """The first release's configuration (tokens, K=1, third-person) with --image-aug: trained with SPEC §5's
    augmentation, served with the centre crop, in its own run folder."""
    out = tmp_path / "qs"
    cmd = [sys.executable, str(ROOT / "vla_scripts/quickstart.py"), "--out", str(out), "--quick", "--serve",
           "--tasks", "drawer-open-v3", "--head", "tokens", "--action-chunk", "1", "--no-wrist", "--image-aug"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    results = json.loads((out / "results_metaworld-aug.json").read_text())
    assert results["image_aug"] is True and results["policy"].startswith("policy server")
    assert json.loads((out / "runs/metaworld-aug/run_config.json").read_text())["vla"]["image_aug"] is True
    assert results["center_crop"] is True  # as the server's /metadata reported it


def test_reused_demonstrations_must_match_the_count_asked_for(tmp_path) -> None:
    """A folder collected with 2 demonstrations per task is not silently reused for a run that asks for 3."""
    from prismatic.eval.metaworld import demonstrations
    from prismatic.eval.metaworld.dataset import write_dataset
    from prismatic.eval.metaworld.experts import expert_episodes

    tasks = ["button-press-topdown-v3"]
    write_dataset(expert_episodes(tasks[0], 2, seed=0, size=32), tmp_path / "data", size=32, progress=False)
    assert demonstrations.collect_demonstrations(tmp_path / "data", tasks, 2, seed=0) is None  # reused as it is
    with pytest.raises(SystemExit, match="holds 2 demonstrations, not the 3 per task x 1 tasks"):
        demonstrations.collect_demonstrations(tmp_path / "data", tasks, 3, seed=0)


def test_demonstrations_are_recorded_and_reused_only_for_the_same_seed_and_counts(tmp_path) -> None:
    """collection.json records the seed and each task's count: other counts, or another seed's goals, are refused;
    --task-episodes and the default's button-press scale reach the collection as a count per task."""
    from prismatic.eval.metaworld import demonstrations, quickstart

    args = quickstart.parse_args(["--tasks", "reach-v3,drawer-open-v3", "--episodes-per-task", "2",
                                  "--task-episodes", "reach-v3=1"])
    assert args.episode_counts == {"reach-v3": 1, "drawer-open-v3": 2}
    # the default task set: button-press-topdown gets 1.35x the others' count, unless overridden
    args = quickstart.parse_args([])
    assert args.episode_counts == {"window-open-v3": 100, "button-press-topdown-v3": 135, "drawer-open-v3": 100}
    args = quickstart.parse_args(["--episodes-per-task", "200", "--task-episodes", "drawer-open-v3=50"])
    assert args.episode_counts == {"window-open-v3": 200, "button-press-topdown-v3": 270, "drawer-open-v3": 50}
    args = quickstart.parse_args(["--task-episodes", "button-press-topdown-v3=100"])
    assert set(args.episode_counts.values()) == {100}
    with pytest.raises(SystemExit):  # argparse's error: a task that is not in --tasks
        quickstart.parse_args(["--tasks", "reach-v3", "--task-episodes", "drawer-open-v3=3"])

    data = tmp_path / "data"
    collected = demonstrations.collect_demonstrations(data, ["reach-v3"], {"reach-v3": 1}, seed=3)
    assert collected is not None  # collected
    assert json.loads((data / "collection.json").read_text()) == {"seed": 3, "episodes": {"reach-v3": 1}}
    assert demonstrations.collect_demonstrations(data, ["reach-v3"], 1, seed=3) is None  # reused
    with pytest.raises(SystemExit, match="holds the demonstrations of .*'seed': 3.* not the .*'seed': 4"):
        demonstrations.collect_demonstrations(data, ["reach-v3"], 1, seed=4)
    with pytest.raises(SystemExit, match="holds the demonstrations of .* not the .*'action_noise': 0.3"):
        demonstrations.collect_demonstrations(data, ["reach-v3"], 1, seed=3, action_noise=0.3)


def test_two_quick_starts_on_one_folder_collect_once(tmp_path) -> None:
    """Variants of one seed started at once (the experiment runner's jobs): one collects, the other waits for it on
    the folder's lock and reuses the demonstrations instead of writing the same dataset beside it."""
    from concurrent.futures import ThreadPoolExecutor

    from prismatic.eval.metaworld import demonstrations

    data = tmp_path / "data"
    with ThreadPoolExecutor(2) as pool:
        minutes = list(pool.map(lambda _: demonstrations.collect_demonstrations(data, ["reach-v3"], 1, seed=3),
                                range(2)))
    assert sorted(m is None for m in minutes) == [False, True]  # one collected, one reused
    assert json.loads((data / "collection.json").read_text()) == {"seed": 3, "episodes": {"reach-v3": 1}}


def test_the_peak_learning_rate_is_part_of_the_variant() -> None:
    from prismatic.eval.metaworld import quickstart

    assert quickstart.parse_args([]).variant.learning_rate is None  # the recipe's 1e-3
    variant = quickstart.parse_args(["--learning-rate", "5e-4"]).variant
    assert variant.learning_rate == 5e-4 and variant.name == "metaworld-tokens-parallel-k8-x4-wrist-lr0.0005"
    assert variant.train_args()[-2:] == ["--vla.learning_rate", "0.0005"]
    with pytest.raises(SystemExit):
        quickstart.parse_args(["--learning-rate", "0"])


def test_the_trainer_seed_is_part_of_the_variant() -> None:
    from prismatic.eval.metaworld import quickstart

    assert quickstart.parse_args([]).variant.train_seed is None  # the trainer's own default
    variant = quickstart.parse_args(["--train-seed", "9"]).variant
    assert variant.train_seed == 9 and variant.name == "metaworld-tokens-parallel-k8-x4-wrist-ts9"
    assert variant.train_args()[-2:] == ["--seed", "9"]
    with pytest.raises(SystemExit):
        quickstart.parse_args(["--train-seed", "-2"])


def test_the_batch_is_part_of_the_variant() -> None:
    from prismatic.eval.metaworld import quickstart

    variant = quickstart.parse_args(["--batch-size", "16"]).variant
    assert variant.batch_size == 16 and variant.name == "metaworld-tokens-parallel-k8-x4-wrist-b16"
    assert "--vla.max_steps" in variant.train_args()
    with pytest.raises(SystemExit):
        quickstart.parse_args(["--batch-size", "30"])


def test_action_noise_is_recorded_with_the_demonstrations_and_must_match_to_reuse_them(tmp_path) -> None:
    """--action-noise reaches the collection and its record; plain and noisy demonstrations never stand in for each
    other, and a negative noise is refused before anything runs."""
    from prismatic.eval.metaworld import demonstrations, quickstart

    assert quickstart.parse_args([]).action_noise == 0.0
    assert quickstart.parse_args(["--action-noise", "0.3"]).action_noise == 0.3
    with pytest.raises(SystemExit):
        quickstart.parse_args(["--action-noise", "-0.3"])
    data = tmp_path / "data"
    assert demonstrations.collect_demonstrations(data, ["reach-v3"], 1, seed=3, action_noise=0.3) is not None
    assert json.loads((data / "collection.json").read_text()) == {
        "seed": 3, "episodes": {"reach-v3": 1}, "action_noise": 0.3}
    assert demonstrations.collect_demonstrations(data, ["reach-v3"], 1, seed=3, action_noise=0.3) is None  # reused
    with pytest.raises(SystemExit, match="holds the demonstrations of .*'action_noise': 0.3.* not the"):
        demonstrations.collect_demonstrations(data, ["reach-v3"], 1, seed=3)
    (data / "collection.json").unlink()  # data from before the record: not known to be noisy
    with pytest.raises(SystemExit, match="not known to have --action-noise 0.3"):
        demonstrations.collect_demonstrations(data, ["reach-v3"], 1, seed=3, action_noise=0.3)


def test_suite_mt10_is_metaworlds_ten_tasks_each_with_an_instruction_and_an_expert() -> None:
    from prismatic.eval.metaworld import quickstart
    from prismatic.eval.metaworld.env import TASK_INSTRUCTIONS, import_metaworld

    args = quickstart.parse_args(["--suite", "mt10"])
    assert args.tasks == quickstart.MT10_TASKS and len(set(args.tasks)) == 10
    assert args.episode_counts["button-press-topdown-v3"] == 135 and args.episode_counts["reach-v3"] == 100
    assert len({TASK_INSTRUCTIONS[t] for t in args.tasks}) == 10  # the instruction alone tells the task
    assert set(args.tasks) <= set(import_metaworld().policies.ENV_POLICY_MAP)
    assert quickstart.parse_args([]).tasks == quickstart.DEFAULT_TASKS  # the default stays the three tasks
    assert quickstart.parse_args(["--suite", "mt10", "--tasks", "reach-v3"]).tasks == ["reach-v3"]
