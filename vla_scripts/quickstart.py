"""The main job on its embedded tiny default: a tiny VLA learns Meta-World tasks from pixels and language.

    python vla_scripts/quickstart.py [--out quickstart_out] [--serve | --policy-url URL] [--quick] [--seed S]
        [--head tokens|tokens-parallel|l1 --action-chunk K --execute-steps E] [--[no-]wrist] [--[no-]proprio] [--image-aug]
        [--episodes-per-task N] [--task-episodes TASK=N ...] [--action-noise SIGMA]

1. collects demonstrations with Meta-World's scripted experts (randomized training goals) and writes them as an
   RLDS dataset with tensorflow-datasets (``OUT/data/metaworld_mt``: primary and wrist frames, state, actions);
2. trains the tiny fused DINO+SigLIP-style VLA ``tiny+mx-metaworld`` on it with ``vla_scripts/train.py`` (the same
   FSDP entrypoint as the 7B runs), which exports it in the released HF layout (``OUT/runs/<run>/hf``);
3. evaluates it closed-loop on held-out goals through ``predict_action`` (or, with ``--serve``, through the policy
   server and ``PolicyClient`` as a robot would), beside the scripted expert and a random policy;
4. prints the success table and writes ``OUT/results_<variant>.json`` (and a copy as ``OUT/results.json``),
   training curves (``OUT/training_curves_<run>.png``) and rollout GIFs (``OUT/videos/<variant>/``).

The variant (:mod:`prismatic.eval.metaworld.variants`) names the run and its outputs. The default, chosen on
validation seeds (docs/results.md), is the parallel token head on 8-step chunks, 4 executed per query, with the
wrist camera: it trains ``runs/metaworld-tokens-parallel-k8-wrist`` (``--vla.action_head tokens-parallel
--vla.action_chunk 8 --vla.camera_views '[primary, wrist]'``) and writes
``results_metaworld-tokens-parallel-k8-x4-wrist.json``; ``--head l1`` trains the previous default, the l1 head on
the same chunks. The first release's configuration
(tokens head, K=1, third-person camera: ``--head tokens --action-chunk 1 --no-wrist``) is ``metaworld`` and keeps
that release's output paths (``runs/metaworld``, ``training_curves.png``, ``videos/``). Variants on one ``--out``
share the demonstrations and the held-out goals without overwriting each other's results.

Each stage reuses what a previous run of the same ``--out`` finished (the dataset, the trained run, the baselines
on the same goals), and resumes a half-finished training run from its last checkpoint, so an interrupted quick start
resumes. ``--quick`` is the plumbing check CI runs: a few training steps, two episodes.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Mapping, Optional

from prismatic.eval.metaworld.variants import EMA_DECAY, QUICKSTART_DEFAULT, Variant

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_TASKS = ["window-open-v3", "button-press-topdown-v3", "drawer-open-v3"]
VLA_TYPE = "tiny+mx-metaworld"
DATASET_MODULE = "prismatic.eval.metaworld.dataset"
UNNORM_KEY = "metaworld_mt"
#: Demonstrations of a task per demonstration of the others (``--episodes-per-task``), so that each task gets about
#: as many training transitions: button-press-topdown's expert episodes are about 65 steps against about 88 for
#: window-open and drawer-open. Chosen on validation seeds 100-102 by the rule docs/results.md wrote down before
#: the runs ("As many button-press transitions as the other tasks'"); ``--task-episodes TASK=N`` overrides it.
TASK_EPISODE_SCALE = {"button-press-topdown-v3": 1.35}
#: Training checkpoints every this many steps (the trainer keeps the last two), so that an interrupted run resumes
#: near where it stopped instead of from scratch (the trainer's default interval is the whole 2,500-step run).
SAVE_INTERVAL = 250


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("quickstart_out"))
    parser.add_argument("--tasks", default=",".join(DEFAULT_TASKS), help="comma-separated Meta-World v3 tasks")
    parser.add_argument("--episodes-per-task", type=int, default=100,
                        help="expert demonstrations per task (button-press-topdown: 1.35x this, for as many "
                             "transitions as the others)")
    parser.add_argument("--task-episodes", action="append", default=[], metavar="TASK=N",
                        help="another count for one task (repeatable), e.g. button-press-topdown-v3=100")
    parser.add_argument("--action-noise", type=float, default=0.0, metavar="SIGMA",
                        help="collect the demonstrations executing the expert's xyz actions plus Gaussian noise of "
                             "this std while recording its own actions (DART); 0: plain expert rollouts")
    parser.add_argument("--eval-episodes", type=int, default=20, help="held-out-goal episodes per task")
    parser.add_argument("--train-steps", type=int, default=None, help="default: the experiment's max_steps")
    parser.add_argument("--eval-max-steps", type=int, default=None, help="episode cap (default: per task)")
    parser.add_argument("--serve", action="store_true", help="evaluate through vla_scripts/deploy.py + PolicyClient")
    parser.add_argument("--policy-url", default=None, help="evaluate through an already running policy server")
    parser.add_argument("--quick", action="store_true",
                        help="plumbing check: 4 demos, 3 training steps, 2 episodes of at most 20 steps per task")
    parser.add_argument("--seed", type=int, default=0)
    default = QUICKSTART_DEFAULT
    parser.add_argument("--head", default=default.head, choices=["tokens", "tokens-parallel", "l1"],
                        help=f"action head (prismatic.models.action_heads; default {default.head})")
    parser.add_argument("--action-chunk", type=int, default=default.chunk,
                        help=f"actions per query (K; default {default.chunk})")
    parser.add_argument("--execute-steps", type=int, default=None,
                        help=f"actions of each chunk executed open-loop before re-querying (default: "
                             f"{default.execute_steps} for K={default.chunk}, else all K)")
    parser.add_argument("--wrist", action=argparse.BooleanOptionalAction, default=default.wrist,
                        help="the model also sees the wrist camera (--vla.camera_views '[primary, wrist]')")
    parser.add_argument("--proprio", action=argparse.BooleanOptionalAction, default=default.proprio,
                        help="the model also reads the 4-D robot state (--vla.proprio_dim 4)")
    parser.add_argument("--image-aug", action="store_true",
                        help="train with SPEC §5's image augmentation and evaluate on the centre crop")
    parser.add_argument("--lr-schedule", default="cosine", choices=["cosine", "constant"],
                        help="cosine: the recipe's warm-up and cosine decay; constant: the paper's constant rate")
    parser.add_argument("--learning-rate", type=float, default=default.learning_rate, metavar="LR",
                        help="peak learning rate (default: the recipe's, tiny+mx-metaworld's 1e-3)")
    parser.add_argument("--train-seed", type=int, default=None, metavar="N",
                        help="the trainer's --seed (initialization and data shuffle; default: the trainer's, 7); "
                             "the run is named -ts<N>, so trainings of one recipe on the same demonstrations differ")
    parser.add_argument("--batch-size", type=int, default=None, metavar="B",
                        help="training batch (default: the recipe's 32) on the recipe's samples: 2,500 x 32 / B steps "
                             "and 100 x 32 / B warm-up steps; the run is named -b<B>")
    parser.add_argument("--ema", action="store_true",
                        help="keep a moving average of the weights in training (--vla.ema_decay "
                             f"{EMA_DECAY}) and evaluate it")
    args = parser.parse_args(argv)
    if args.execute_steps is None and args.action_chunk == default.chunk:
        args.execute_steps = default.execute_steps
    try:
        args.variant = Variant(args.head, args.action_chunk, args.execute_steps, args.wrist, args.proprio,
                               args.lr_schedule, args.image_aug, args.ema, args.learning_rate, args.train_seed,
                               args.batch_size)
    except ValueError as e:
        parser.error(str(e))
    from prismatic.eval.metaworld.experts import check_action_noise

    try:
        check_action_noise(args.action_noise)
    except ValueError as e:
        parser.error(str(e))
    if args.quick:
        args.episodes_per_task, args.eval_episodes, args.train_steps = 4, 2, args.train_steps or 3
        args.eval_max_steps = args.eval_max_steps or 20
        args.task_episodes = []
    from prismatic.eval.metaworld.collect import parse_task_episodes

    args.tasks = [t for t in args.tasks.split(",") if t]
    scaled = {task: round(TASK_EPISODE_SCALE.get(task, 1.0) * args.episodes_per_task) for task in args.tasks}
    try:
        args.episode_counts = parse_task_episodes(args.task_episodes, args.tasks, scaled)
    except ValueError as e:
        parser.error(str(e))
    return args


def collect_demonstrations(data_dir: Path, tasks: list[str], episodes_per_task: int | Mapping[str, int],
                           seed: int, action_noise: float = 0.0) -> Optional[float]:
    """Collect the demonstrations unless this version of them is there; returns the minutes spent (``None``: reused).

    Holds ``DATA_DIR/.collection.lock`` throughout, so quick starts of several variants started at once on one
    ``--out`` (the experiment runner's jobs) collect once: the others wait, then reuse what the first wrote.
    """
    data_dir.mkdir(parents=True, exist_ok=True)
    with open(data_dir / ".collection.lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"[1/4] waiting for another quick start that is collecting into {data_dir}")
            fcntl.flock(lock, fcntl.LOCK_EX)
        return _collect_demonstrations(data_dir, tasks, episodes_per_task, seed, action_noise)


def _collect_demonstrations(data_dir: Path, tasks: list[str], episodes_per_task: int | Mapping[str, int],
                            seed: int, action_noise: float = 0.0) -> Optional[float]:
    """:func:`collect_demonstrations` under its lock.

    ``DATA_DIR/collection.json`` records the seed, the count per task and, when not 0, the action noise; reusing
    demonstrations of another seed, other counts or another noise is refused (data collected before that file
    existed is checked by its total). An older version (1.0.0: no wrist frames) is left in place, untouched and no
    longer read: the pipeline reads the newest version in ``metaworld_mt/``, and the new one holds the same episodes
    plus the wrist frames.
    """
    from prismatic.eval.metaworld.collect import episode_counts
    from prismatic.eval.metaworld.dataset import DATASET_NAME, DATASET_VERSION
    from prismatic.vla.datasets.rlds.reader import load_builder

    counts = episode_counts(tasks, episodes_per_task)
    asked: dict[str, Any] = {"seed": seed, "episodes": counts}
    if action_noise:  # absent for plain rollouts, so the records written before the option still match
        asked["action_noise"] = action_noise
    record = data_dir / "collection.json"
    dataset_dir = data_dir / DATASET_NAME
    info = dataset_dir / DATASET_VERSION / "dataset_info.json"
    if info.is_file():
        fix = f"Use another --out, or delete {data_dir} to collect them again."
        if record.is_file():
            held = json.loads(record.read_text())
            if held != asked:
                raise SystemExit(f"{dataset_dir / DATASET_VERSION} holds the demonstrations of {held}, not the "
                                 f"{asked} asked for: training on them would mislabel the run. {fix}")
        elif action_noise:
            raise SystemExit(f"{dataset_dir / DATASET_VERSION} holds demonstrations without a record of how they were "
                             f"collected, so not known to have --action-noise {action_noise}. {fix}")
        else:
            builder = load_builder(f"{DATASET_NAME}:{DATASET_VERSION}", data_dir)
            held = sum(split.num_examples for split in builder.info.splits.values())
            if held != sum(counts.values()):
                raise SystemExit(f"{dataset_dir / DATASET_VERSION} holds {held} demonstrations, not the "
                                 f"{_describe(counts)} asked for: training on them would mislabel the run. {fix}")
        print(f"[1/4] reusing the demonstrations in {dataset_dir / DATASET_VERSION}")
        return None
    old = sorted(path.parent.name for path in dataset_dir.glob("*/dataset_info.json"))
    if old:
        print(f"[1/4] {dataset_dir} holds version {', '.join(old)} of the demonstrations, written before version "
              f"{DATASET_VERSION} added the wrist camera: collecting {DATASET_VERSION} beside it (the old version is "
              f"kept but no longer read; delete {dataset_dir / old[0]} to free the space). Runs already trained "
              f"in {data_dir.parent / 'runs'} are reused as they are: the primary frames, states and actions of "
              f"the two versions are the same.")
    noise = f" (executed with action noise of std {action_noise})" if action_noise else ""
    print(f"[1/4] collecting {_describe(counts)} expert demonstrations{noise}: {', '.join(tasks)}")
    from prismatic.eval.metaworld.collect import collect

    start = time.perf_counter()
    collect(data_dir, tasks, counts, seed=seed, action_noise=action_noise)
    record.write_text(json.dumps(asked, indent=2) + "\n")
    return (time.perf_counter() - start) / 60


def _describe(counts: Mapping[str, int]) -> str:
    values = set(counts.values())
    if len(values) == 1:
        return f"{values.pop()} per task x {len(counts)} tasks"
    return ", ".join(f"{n} {task}" for task, n in counts.items())


def training_loop_minutes(metrics_jsonl: Path) -> float:
    """Minutes the training loop ran (the sum of the logged step times): the same whether the run was trained in
    one go, resumed after an interruption (the trainer truncates the log to the checkpoint's step) or reused."""
    rows = [json.loads(line) for line in metrics_jsonl.read_text().splitlines() if line.strip()]
    return sum(r["step_time"] for r in rows if "step_time" in r) / 60


def train_vla(data_dir: Path, run_root: Path, train_steps: int | None, variant: Variant = Variant()
              ) -> tuple[Path, float, Optional[float], str]:
    """Run ``vla_scripts/train.py`` as a user would (resuming from the last checkpoint of a half-finished run);
    returns the run directory, the training loop's minutes, the wall minutes of this call's training process
    (``None`` when a finished run was reused) and what this call did: ``trained`` (from step 0), ``resumed`` or
    ``reused``."""
    run_dir = run_root / variant.run_name
    if (run_dir / "hf" / "config.json").is_file():
        print(f"[2/4] reusing the trained VLA in {run_dir / 'hf'}")
        return run_dir, training_loop_minutes(run_dir / "metrics.jsonl"), None, "reused"
    cmd = [sys.executable, str(ROOT / "vla_scripts/train.py"), "--vla.type", VLA_TYPE, "--data_root_dir", str(data_dir),
           "--run_root_dir", str(run_root), "--run_id", run_dir.name, "--dataset_modules", f"[{DATASET_MODULE}]",
           *variant.train_args(), "--vla.action_dim", "4",
           "--wandb", "false", "--data_threads", "2", "--save_interval", str(SAVE_INTERVAL),
           "--export_dtype", "fp32"]  # evaluated in fp32 on the CPU
    if train_steps is not None:
        cmd += ["--vla.max_steps", str(train_steps)]
    resumed = (run_dir / "checkpoints").is_dir() and any((run_dir / "checkpoints").iterdir())
    if resumed:
        cmd += ["--resume", "true"]  # draccus wants a value
    print("[2/4] training:", " ".join(cmd[1:]))
    start = time.perf_counter()
    subprocess.run(cmd, check=True)
    return (run_dir, training_loop_minutes(run_dir / "metrics.jsonl"), (time.perf_counter() - start) / 60,
            "resumed" if resumed else "trained")


def baselines(out: Path, tasks: list[str], episodes: int, max_steps: Optional[int], seed: int) -> dict[str, Any]:
    """The scripted expert's and a random policy's results on the held-out goals, reused from ``OUT/baselines.json``
    when it was written for the same tasks, episodes, step limit and seed (they do not depend on the VLA)."""
    from prismatic.eval.metaworld.evaluate import evaluate
    from prismatic.eval.metaworld.experts import ExpertPolicy, RandomPolicy
    from prismatic.util.jsonable import write_json_atomic

    key = {"tasks": tasks, "episodes": episodes, "max_steps": max_steps, "seed": seed}
    path = out / "baselines.json"
    if path.is_file():
        cached = json.loads(path.read_text())
        if cached.get("key") == key:
            print("[4/4] baselines: reusing the scripted expert's and the random policy's results on these goals")
            return cached["results"]
    print("[4/4] baselines: the scripted expert and a random policy")
    results = {"expert": evaluate(ExpertPolicy(), tasks, episodes, max_steps, seed=seed, progress=False),
               "random": evaluate(RandomPolicy(seed), tasks, episodes, max_steps, seed=seed, progress=False)}
    write_json_atomic(path, {"key": key, "results": results})  # variants of this seed may run beside this one
    return results


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(checkpoint: Path) -> tuple[subprocess.Popen, str]:
    """``deploy.py`` on the checkpoint, which brings its own policy settings (crop, chunk, execute steps)."""
    port = _free_port()
    proc = subprocess.Popen([sys.executable, str(ROOT / "vla_scripts/deploy.py"), "--openvla_path", str(checkpoint),
                             "--port", str(port)])
    url = f"http://127.0.0.1:{port}"
    from prismatic.serving.client import PolicyClient

    deadline = time.time() + 300
    with PolicyClient(url, timeout=5) as client:
        while time.time() < deadline:
            if proc.poll() is not None:
                raise RuntimeError(f"the policy server exited with code {proc.returncode}")
            try:
                client.health()
                return proc, url
            except Exception:  # not up yet
                time.sleep(1)
    proc.kill()
    raise TimeoutError(f"the policy server at {url} did not come up within 300 s")


def main(argv: list[str] | None = None) -> dict:
    start = time.perf_counter()
    args = parse_args(argv)
    variant: Variant = args.variant
    os.environ.setdefault("WANDB_MODE", "disabled")
    # TensorFlow's start-up notices and tf.data's "element sat unconsumed" warnings (the prefetch buffer is full
    # because the model step is the bottleneck, as it should be) would bury the progress bars; errors still show
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    out = args.out.resolve()
    tasks = args.tasks
    from prismatic.eval.metaworld.env import ensure_headless_gl

    ensure_headless_gl()  # fail now, naming the package to install, not after training
    collect_minutes = collect_demonstrations(out / "data", tasks, args.episode_counts, args.seed,
                                             args.action_noise)
    run_dir, train_minutes, train_wall_minutes, training = train_vla(out / "data", out / "runs", args.train_steps,
                                                                     variant)

    from prismatic.eval.metaworld.evaluate import evaluate, format_results_table, plot_training_curves
    from prismatic.eval.policies import InProcessPolicy, RemotePolicy
    from prismatic.models.checkpoint import load_checkpoint
    from prismatic.util.jsonable import write_json_atomic

    server = None
    if args.serve and not args.policy_url:
        server, args.policy_url = start_server(run_dir / "hf")
    try:
        # The checkpoint's policy settings say how to crop, which key un-normalizes and how many actions of a chunk
        # to execute; only a run trained before a variant's execute steps changed needs telling (an override).
        if args.policy_url:
            policy, how = RemotePolicy(args.policy_url, unnorm_key=UNNORM_KEY), f"policy server {args.policy_url}"
        else:
            from prismatic.util.cuda_setup import configure_cuda

            device = "cuda" if configure_cuda() else "cpu"  # the GPU when there is one (TF32, allocator settings)
            model, processor = load_checkpoint(run_dir / "hf", device=device)
            policy, how = InProcessPolicy(model, processor, unnorm_key=UNNORM_KEY), "in-process predict_action"
        center_crop = None if policy.settings is None else policy.settings.center_crop
        execute = variant.execute_steps or variant.chunk
        saved = policy.execute_steps or variant.chunk  # None: a server without settings executes whole chunks
        print(f"[3/4] evaluating the VLA {variant.name} ({how}) on {args.eval_episodes} held-out goals per task")
        first = variant.is_first_release  # that configuration keeps the paths of the first release
        vla = evaluate(policy, tasks, args.eval_episodes, args.eval_max_steps, seed=args.seed,
                       video_dir=out / "videos" if first else out / "videos" / variant.name,
                       results_path=out / ("eval_vla.json" if first else f"eval_{variant.name}.json"),
                       execute_steps=None if saved == execute else execute)
    finally:
        if server is not None:
            server.terminate()
            server.wait(timeout=30)
    base = baselines(out, tasks, args.eval_episodes, args.eval_max_steps, args.seed)
    curves = out / ("training_curves.png" if variant.is_first_release else f"training_curves_{run_dir.name}.png")
    plot_training_curves(run_dir / "metrics.jsonl", curves)

    results = {
        "variant": variant.name,
        "tasks": {t: {"success_rate": r["success_rate"], "stderr": r["stderr"], "episodes": r["episodes"],
                      "mean_episode_length": r["mean_episode_length"], "videos": r["videos"]}
                  for t, r in vla["tasks"].items()},
        "mean_success_rate": vla["mean_success_rate"],
        "mean_success_stderr": vla["mean_success_stderr"],
        "seed": args.seed,
        # the training loop's minutes (logged step times; the same for a resumed or reused run), the training
        # process's wall minutes in this call (start-up, statistics and export included; None when reused), the
        # demonstrations' minutes (None when reused) and this whole call's
        "train_minutes": train_minutes,
        "train_wall_minutes": train_wall_minutes,
        "collect_minutes": collect_minutes,
        "training": training,
        # whether end_to_end_minutes is a whole quick start's (demonstrations collected, trained from step 0) rather
        # than the part of one that a resumed or reusing call ran
        "end_to_end_complete": collect_minutes is not None and training == "trained",
        "baselines": {name: {"mean_success_rate": r["mean_success_rate"],
                             "tasks": {t: e["success_rate"] for t, e in r["tasks"].items()}}
                      for name, r in base.items()},
        "policy": how,
        "head": variant.head,
        "action_chunk": variant.chunk,
        "execute_steps": variant.execute_steps,
        "inputs": variant.inputs,
        "image_aug": variant.image_aug,
        "center_crop": center_crop,  # how the frames were cropped at evaluation (None: a server that does not say)
        "checkpoint": str(run_dir / "hf"),
        "settings": {"tasks": tasks, "episodes_per_task": args.episodes_per_task, "episode_counts": args.episode_counts,
                     "action_noise": args.action_noise,
                     "eval_episodes": args.eval_episodes,
                     "train_steps": args.train_steps, "eval_max_steps": args.eval_max_steps, "quick": args.quick},
    }
    results["end_to_end_minutes"] = (time.perf_counter() - start) / 60
    write_json_atomic(out / f"results_{variant.name}.json", results)
    write_json_atomic(out / "results.json", results)  # the latest run's, where the first release wrote it
    print()
    print(format_results_table({f"tiny VLA ({variant.name})": vla, "scripted expert": base["expert"],
                                "random": base["random"]}))
    partial = "" if results["end_to_end_complete"] else (
        f" (this call only: demonstrations {'collected' if collect_minutes is not None else 'reused'}, "
        f"training {training})")
    print(f"\ntraining: {train_minutes:.1f} min; end to end: {results['end_to_end_minutes']:.1f} min{partial}; "
          f"results, curves and rollout GIFs in {out}")
    return results


if __name__ == "__main__":
    main()
