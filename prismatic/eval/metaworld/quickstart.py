"""The main job on its embedded tiny default: a tiny VLA learns Meta-World tasks from pixels and language.

    python vla_scripts/quickstart.py [--out quickstart_out] [--serve | --policy-url URL] [--quick] [--seed S]
        [--head tokens|fast|tokens-parallel|l1|flow --action-chunk K --execute-steps E] [--[no-]wrist] [--[no-]proprio] [--image-aug]
        [--episodes-per-task N] [--task-episodes TASK=N ...] [--action-noise SIGMA]

1. collects demonstrations with Meta-World's scripted experts (randomized training goals) and writes them as an
   RLDS dataset with tensorflow-datasets (``OUT/data/metaworld_mt``: primary and wrist frames, state, actions);
2. trains the tiny fused DINO+SigLIP-style VLA ``tiny+mx-metaworld`` on it with the trainer (the same FSDP entry
   point as the 7B runs, :mod:`~prismatic.eval.metaworld.training`), which exports it in the released HF layout
   (``OUT/runs/<run>/hf``);
3. evaluates it closed-loop on held-out goals through ``predict_action`` (or, with ``--serve``, through the policy
   server and ``PolicyClient`` as a robot would), beside the scripted expert and a random policy;
4. prints the success table and writes ``OUT/results_<variant>.json`` (and a copy as ``OUT/results.json``),
   training curves (``OUT/training_curves_<run>.png``) and rollout GIFs (``OUT/videos/<variant>/``).

The stages are modules of their own: :mod:`~prismatic.eval.metaworld.demonstrations` (collection, its lock and
reuse check), :mod:`~prismatic.eval.metaworld.training` (the trainer in its own process),
:mod:`~prismatic.eval.metaworld.policy_server` (``--serve``), :mod:`~prismatic.eval.metaworld.results` (baselines,
the results record); this module parses the command line and runs them in turn. ``vla_scripts/quickstart.py`` is
its command line, and ``python -m prismatic.eval.metaworld.quickstart`` the same (the experiment runner's).

The variant (:class:`~prismatic.eval.metaworld.variants.QuickstartVariant`) names the run and its outputs. The
default, chosen on validation seeds (docs/results.md), is the parallel token head on 8-step chunks, 4 executed per
query, with the wrist camera: it trains ``runs/metaworld-tokens-parallel-k8-wrist`` (``--vla.action_head tokens-
parallel --vla.action_chunk 8 --vla.camera_views '[primary, wrist]'``) and writes ``results_metaworld-tokens-
parallel-k8-x4-wrist.json``; ``--head l1`` trains the previous default, the l1 head on the same chunks. The first
release's configuration (tokens head, K=1, third-person camera: ``--head tokens --action-chunk 1 --no-wrist``) is
``metaworld`` and keeps that release's output paths (``runs/metaworld``, ``training_curves.png``, ``videos/``).
Variants on one ``--out`` share the demonstrations and the held-out goals without overwriting each other's results.

Each stage reuses what a previous run of the same ``--out`` finished (the dataset, the trained run, the baselines
on the same goals), and resumes a half-finished training run from its last checkpoint, so an interrupted quick start
resumes. ``--quick`` is the plumbing check CI runs: a few training steps, two episodes.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from prismatic.eval.metaworld.demonstrations import collect_demonstrations
from prismatic.eval.metaworld.results import baselines, results_record
from prismatic.eval.metaworld.training import train_vla
from prismatic.eval.metaworld.variants import EMA_DECAY, FLOW_CONTEXTS, HEADS, QUICKSTART_DEFAULT, QuickstartVariant

DEFAULT_TASKS = ["window-open-v3", "button-press-topdown-v3", "drawer-open-v3"]
#: Meta-World's MT10 (Yu et al. 2019): one policy, ten tasks, two pairs sharing a scene (drawer and window open /
#: close), contact-rich peg insertion and pick-place; the instruction chooses the task.
MT10_TASKS = ["reach-v3", "push-v3", "pick-place-v3", "door-open-v3", "drawer-open-v3", "drawer-close-v3",
              "button-press-topdown-v3", "peg-insert-side-v3", "window-open-v3", "window-close-v3"]
SUITES = {"mt3": DEFAULT_TASKS, "mt10": MT10_TASKS}
UNNORM_KEY = "metaworld_mt"
#: Demonstrations of a task per demonstration of the others (``--episodes-per-task``), so that each task gets about
#: as many training transitions: button-press-topdown's expert episodes are about 65 steps against about 88 for
#: window-open and drawer-open. Chosen on validation seeds 100-102 by the rule docs/results.md wrote down before
#: the runs ("As many button-press transitions as the other tasks'"); ``--task-episodes TASK=N`` overrides it.
TASK_EPISODE_SCALE = {"button-press-topdown-v3": 1.35}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The quick start's flags, checked, with ``variant`` (a :class:`QuickstartVariant`) and ``episode_counts``
    (demonstrations per task) derived from them; ``--quick`` shrinks every stage to a plumbing check."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("quickstart_out"))
    parser.add_argument("--suite", default="mt3", choices=sorted(SUITES),
                        help="the task list: mt3 (the quick start's three tasks) or mt10 (Meta-World's MT10)")
    parser.add_argument("--tasks", default=None, help="comma-separated Meta-World v3 tasks (instead of --suite)")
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
    parser.add_argument("--serve", action="store_true", help="evaluate through the policy server + PolicyClient")
    parser.add_argument("--policy-url", default=None, help="evaluate through an already running policy server")
    parser.add_argument("--quick", action="store_true",
                        help="plumbing check: 4 demos, 3 training steps, 2 episodes of at most 20 steps per task")
    parser.add_argument("--seed", type=int, default=0)
    default = QUICKSTART_DEFAULT
    parser.add_argument("--head", default=default.head, choices=list(HEADS),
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
    parser.add_argument("--flow-context", default="slots", choices=list(FLOW_CONTEXTS),
                        help="with --head flow: condition on the placeholders' states (slots) or cross-attend to the "
                             "prefix (prefix); the run is named -flow-prefix-k<K>")
    parser.add_argument("--bf16", action="store_true",
                        help="train under bf16 autocast with fp32 master weights (evaluated in fp32); the run is "
                             "named -bf16")
    parser.add_argument("--ema", action="store_true",
                        help="keep a moving average of the weights in training (--vla.ema_decay "
                             f"{EMA_DECAY}) and evaluate it")
    args = parser.parse_args(argv)
    if args.execute_steps is None and args.action_chunk == default.chunk:
        args.execute_steps = default.execute_steps
    try:
        args.variant = QuickstartVariant(args.head, args.action_chunk, args.execute_steps, args.wrist, args.proprio,
                               args.lr_schedule, args.image_aug, args.ema, args.learning_rate, args.train_seed,
                                         args.batch_size, args.flow_context, args.bf16)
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

    args.tasks = [t for t in args.tasks.split(",") if t] if args.tasks is not None else list(SUITES[args.suite])
    scaled = {task: round(TASK_EPISODE_SCALE.get(task, 1.0) * args.episodes_per_task) for task in args.tasks}
    try:
        args.episode_counts = parse_task_episodes(args.task_episodes, args.tasks, scaled)
    except ValueError as e:
        parser.error(str(e))
    return args


def main(argv: list[str] | None = None) -> dict:
    """Run the quick start's four stages on the command line ``argv``; returns the results record it wrote."""
    start = time.perf_counter()
    args = parse_args(argv)
    variant: QuickstartVariant = args.variant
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
        from prismatic.eval.metaworld.policy_server import start_server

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

    settings = {"tasks": tasks, "episodes_per_task": args.episodes_per_task, "episode_counts": args.episode_counts,
                "action_noise": args.action_noise, "eval_episodes": args.eval_episodes,
                "train_steps": args.train_steps, "eval_max_steps": args.eval_max_steps, "quick": args.quick}
    results = results_record(variant=variant, vla=vla, base=base, seed=args.seed, train_minutes=train_minutes,
                             train_wall_minutes=train_wall_minutes, collect_minutes=collect_minutes,
                             training=training, policy=how, center_crop=center_crop, checkpoint=run_dir / "hf",
                             settings=settings)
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
