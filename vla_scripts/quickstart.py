"""The main job on its embedded tiny default: a tiny VLA learns Meta-World tasks from pixels and language.

    python vla_scripts/quickstart.py [--out quickstart_out] [--serve | --policy-url URL] [--quick]

1. collects demonstrations with Meta-World's scripted experts (randomized training goals) and writes them as an
   RLDS dataset with tensorflow-datasets (``OUT/data/metaworld_mt``);
2. trains the tiny fused DINO+SigLIP-style VLA ``tiny+mx-metaworld`` on it with ``vla_scripts/train.py`` (the same
   FSDP entrypoint as the 7B runs), which exports it in the released HF layout (``OUT/runs/metaworld/hf``);
3. evaluates it closed-loop on held-out goals through ``predict_action`` (or, with ``--serve``, through the policy
   server and ``PolicyClient`` as a robot would), beside the scripted expert and a random policy;
4. prints the success table and writes ``OUT/results.json``, ``OUT/training_curves.png`` and rollout GIFs.

Each stage reuses what a previous run of the same ``--out`` finished (the dataset, the trained run), so an
interrupted quick start resumes. ``--quick`` is the plumbing check CI runs: a few training steps, two episodes.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_TASKS = ["window-open-v3", "button-press-topdown-v3", "drawer-open-v3"]
VLA_TYPE = "tiny+mx-metaworld"
DATASET_MODULE = "prismatic.eval.metaworld.dataset"
UNNORM_KEY = "metaworld_mt"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("quickstart_out"))
    parser.add_argument("--tasks", default=",".join(DEFAULT_TASKS), help="comma-separated Meta-World v3 tasks")
    parser.add_argument("--episodes-per-task", type=int, default=100, help="expert demonstrations per task")
    parser.add_argument("--eval-episodes", type=int, default=20, help="held-out-goal episodes per task")
    parser.add_argument("--train-steps", type=int, default=None, help="default: the experiment's max_steps")
    parser.add_argument("--eval-max-steps", type=int, default=None, help="episode cap (default: per task)")
    parser.add_argument("--serve", action="store_true", help="evaluate through vla_scripts/deploy.py + PolicyClient")
    parser.add_argument("--policy-url", default=None, help="evaluate through an already running policy server")
    parser.add_argument("--quick", action="store_true",
                        help="plumbing check: 4 demos, 3 training steps, 2 episodes of at most 20 steps per task")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--head", default="tokens", choices=["tokens", "tokens-parallel", "l1"],
                        help="action head (prismatic.models.action_heads)")
    parser.add_argument("--action-chunk", type=int, default=1, help="actions per query (K)")
    parser.add_argument("--execute-steps", type=int, default=None,
                        help="actions of each chunk executed open-loop before re-querying (default: all K)")
    args = parser.parse_args(argv)
    if args.execute_steps is not None and not 1 <= args.execute_steps <= args.action_chunk:
        parser.error(f"--execute-steps must be between 1 and --action-chunk={args.action_chunk}")
    if args.quick:
        args.episodes_per_task, args.eval_episodes, args.train_steps = 4, 2, args.train_steps or 3
        args.eval_max_steps = args.eval_max_steps or 20
    return args


def collect_demonstrations(data_dir: Path, tasks: list[str], episodes_per_task: int, seed: int) -> None:
    if (data_dir / "metaworld_mt").is_dir():
        print(f"[1/4] reusing the demonstrations in {data_dir / 'metaworld_mt'}")
        return
    print(f"[1/4] collecting {episodes_per_task} expert demonstrations per task: {', '.join(tasks)}")
    from prismatic.eval.metaworld.collect import collect

    collect(data_dir, tasks, episodes_per_task, seed=seed)


def run_name(head: str, chunk: int) -> str:
    return "metaworld" if (head, chunk) == ("tokens", 1) else f"metaworld-{head}-k{chunk}"


def train_vla(data_dir: Path, run_root: Path, train_steps: int | None, head: str = "tokens", chunk: int = 1
              ) -> tuple[Path, float]:
    """Run ``vla_scripts/train.py`` as a user would; returns the run directory and training minutes."""
    run_dir = run_root / run_name(head, chunk)
    if (run_dir / "hf" / "config.json").is_file():
        print(f"[2/4] reusing the trained VLA in {run_dir / 'hf'}")
        rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
        return run_dir, sum(r["step_time"] for r in rows) / 60
    cmd = [sys.executable, str(ROOT / "vla_scripts/train.py"), "--vla.type", VLA_TYPE, "--data_root_dir", str(data_dir),
           "--run_root_dir", str(run_root), "--run_id", run_dir.name, "--dataset_modules", f"[{DATASET_MODULE}]",
           "--vla.action_head", head, "--vla.action_chunk", str(chunk), "--vla.action_dim", "4",
           "--wandb", "false", "--data_threads", "2", "--export_dtype", "fp32"]  # evaluated in fp32 on the CPU
    if train_steps is not None:
        cmd += ["--vla.max_steps", str(train_steps)]
    if (run_dir / "checkpoints").is_dir() and any((run_dir / "checkpoints").iterdir()):
        cmd.append("--resume")
    print("[2/4] training:", " ".join(cmd[1:]))
    start = time.perf_counter()
    subprocess.run(cmd, check=True)
    return run_dir, (time.perf_counter() - start) / 60


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(checkpoint: Path) -> tuple[subprocess.Popen, str]:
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
    args = parse_args(argv)
    os.environ.setdefault("WANDB_MODE", "disabled")
    # TensorFlow's start-up notices and tf.data's "element sat unconsumed" warnings (the prefetch buffer is full
    # because the model step is the bottleneck, as it should be) would bury the progress bars; errors still show
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    out = args.out.resolve()
    tasks = [t for t in args.tasks.split(",") if t]
    from prismatic.eval.metaworld.env import ensure_headless_gl

    ensure_headless_gl()  # fail now, naming the package to install, not after training
    collect_demonstrations(out / "data", tasks, args.episodes_per_task, args.seed)
    run_dir, train_minutes = train_vla(out / "data", out / "runs", args.train_steps, args.head, args.action_chunk)

    from prismatic.eval.metaworld.evaluate import evaluate, format_results_table, plot_training_curves
    from prismatic.eval.metaworld.experts import ExpertPolicy, RandomPolicy
    from prismatic.eval.policies import InProcessPolicy, RemotePolicy
    from prismatic.models.checkpoint import load_checkpoint

    server = None
    if args.serve and not args.policy_url:
        server, args.policy_url = start_server(run_dir / "hf")
    try:
        if args.policy_url:
            policy, how = RemotePolicy(args.policy_url, unnorm_key=UNNORM_KEY), f"policy server {args.policy_url}"
        else:
            model, processor = load_checkpoint(run_dir / "hf")
            policy, how = InProcessPolicy(model, processor, unnorm_key=UNNORM_KEY), "in-process predict_action"
        print(f"[3/4] evaluating the VLA ({how}) on {args.eval_episodes} held-out goals per task")
        default = run_dir.name == "metaworld"  # the default run keeps the paths of the first release
        vla = evaluate(policy, tasks, args.eval_episodes, args.eval_max_steps, seed=args.seed,
                       video_dir=out / "videos" if default else out / "videos" / run_dir.name,
                       results_path=out / ("eval_vla.json" if default else f"eval_{run_dir.name}.json"),
                       execute_steps=args.execute_steps)
    finally:
        if server is not None:
            server.terminate()
            server.wait(timeout=30)
    print("[4/4] baselines: the scripted expert and a random policy")
    expert = evaluate(ExpertPolicy(), tasks, args.eval_episodes, args.eval_max_steps, seed=args.seed, progress=False)
    random_policy = evaluate(RandomPolicy(args.seed), tasks, args.eval_episodes, args.eval_max_steps, seed=args.seed,
                             progress=False)
    plot_training_curves(run_dir / "metrics.jsonl", out / "training_curves.png")

    results = {
        "tasks": {t: {"success_rate": r["success_rate"], "stderr": r["stderr"], "episodes": r["episodes"],
                      "mean_episode_length": r["mean_episode_length"], "videos": r["videos"]}
                  for t, r in vla["tasks"].items()},
        "mean_success_rate": vla["mean_success_rate"],
        "mean_success_stderr": vla["mean_success_stderr"],
        "train_minutes": train_minutes,
        "baselines": {"expert": {"mean_success_rate": expert["mean_success_rate"],
                                 "tasks": {t: r["success_rate"] for t, r in expert["tasks"].items()}},
                      "random": {"mean_success_rate": random_policy["mean_success_rate"],
                                 "tasks": {t: r["success_rate"] for t, r in random_policy["tasks"].items()}}},
        "policy": how,
        "head": args.head,
        "action_chunk": args.action_chunk,
        "execute_steps": args.execute_steps,
        "checkpoint": str(run_dir / "hf"),
    }
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    print()
    print(format_results_table({"tiny VLA": vla, "scripted expert": expert, "random": random_policy}))
    print(f"\ntraining: {train_minutes:.1f} min; results, curves and rollout GIFs in {out}")
    return results


if __name__ == "__main__":
    main()
