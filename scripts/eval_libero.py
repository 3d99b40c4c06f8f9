#!/usr/bin/env python
"""Evaluate a policy on a LIBERO suite with the OpenVLA release's protocol (prismatic.eval.libero).

    python scripts/eval_libero.py --checkpoint /ckpts/openvla-7b-finetuned-libero-spatial --suite libero_spatial \
        --center-crop --out eval/libero_spatial                  # in-process, on a GPU when there is one
    python scripts/eval_libero.py --policy-url http://127.0.0.1:8000 --suite libero_goal --out eval/goal
    python scripts/eval_libero.py --config configs/eval/libero-spatial-openvla-7b.yml [--trials 5 ...]

Prints per-task and per-suite success with 95 % Wilson intervals and writes ``OUT/episodes.jsonl`` (one line per
episode), ``OUT/summary.json`` and ``OUT/protocol.json``; run it again with the same ``--out`` to resume. Flags left
out (``--center-crop``, ``--execute-steps``, ``--unnorm-key``) are taken from the checkpoint's or server's policy
settings, else the release's defaults; ``--list-suites`` prints the suites the installed LIBERO registers.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import yaml


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", type=Path, default=None, help="a YAML recipe (configs/eval/): option names as keys, "
                   "with '_' for '-'; flags on the command line override it")
    source = p.add_mutually_exclusive_group()
    source.add_argument("--checkpoint", default=None, help="a released-layout checkpoint directory or hub id")
    source.add_argument("--policy-url", default=None, help="a running vla_scripts/deploy.py, e.g. http://host:8000")
    p.add_argument("--api-key", default=None, help="the server's API key (--policy-url)")
    p.add_argument("--suite", default=None, help="libero_spatial, libero_object, libero_goal, libero_10, libero_90, "
                   "or a LIBERO-PRO suite (--list-suites)")
    p.add_argument("--tasks", default="all", help="task indices, e.g. '0,3,5-7' (default: all)")
    p.add_argument("--trials", type=int, default=50, help="episodes per task; episode i starts from initial state i")
    p.add_argument("--init-states", default=None, help="the stored initial states to run instead, e.g. '10-19' "
                   "(a test split beside a validation split 0-9)")
    p.add_argument("--camera-size", type=int, default=None, help="simulator camera resolution (default: the size "
                   "the policy's training frames were recorded at, its settings' cameras[0].recorded, else the "
                   "release's 256)")
    p.add_argument("--out", type=Path, default=None, help="output folder (resumes what it already holds)")
    p.add_argument("--center-crop", action=argparse.BooleanOptionalAction, default=None,
                   help="the centre crop for models trained with image augmentation (default: the policy's setting)")
    p.add_argument("--execute-steps", type=int, default=None, help="actions of each chunk executed open-loop "
                   "(default: the policy's setting, else the whole chunk)")
    p.add_argument("--unnorm-key", default=None, help="statistics key (default: the suite, then <suite>_no_noops)")
    p.add_argument("--gripper", default=None, choices=["absolute_open_1", "raw"],
                   help="the model's gripper convention (default: the policy's, else absolute_open_1)")
    p.add_argument("--max-steps", type=int, default=None, help="policy steps per episode (default: the release's)")
    p.add_argument("--video", action="store_true", help="write an MP4 of every rollout under OUT/videos/")
    p.add_argument("--dtype", default="auto", choices=["auto", "fp32", "bf16"],
                   help="in-process weights (auto: bf16 on CUDA, as the release; fp32 on the CPU)")
    p.add_argument("--device", default="auto", help="in-process device (auto: cuda when available)")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    p.add_argument("--wandb", action="store_true", help="log the success rates to Weights & Biases")
    p.add_argument("--wandb-project", default="openvla-libero")
    p.add_argument("--wandb-entity", default=None)
    p.add_argument("--no-progress", action="store_true", help="no progress bar or status lines")
    p.add_argument("--list-suites", action="store_true", help="print the installed suites and exit")
    return p


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """Flags over the recipe's values over the defaults; unknown recipe keys are refused."""
    parser = build_parser()
    first, _ = parser.parse_known_args(argv)
    if first.config is not None:
        recipe = yaml.safe_load(first.config.read_text()) or {}
        known = {a.dest for a in parser._actions}
        unknown = sorted(set(recipe) - known)
        if unknown:
            parser.error(f"{first.config}: unknown keys {unknown}; the known ones are {sorted(known - {'help'})}")
        parser.set_defaults(**recipe)
    args = parser.parse_args(argv)
    if not args.list_suites:
        missing = [n for n in ("suite", "out") if getattr(args, n) is None]
        if args.checkpoint is None and args.policy_url is None:
            missing.append("checkpoint or policy_url")
        if missing:
            parser.error(f"missing {', '.join('--' + m.replace('_', '-') for m in missing)}")
    return args


def load_policy(args: argparse.Namespace) -> Any:
    """The policy the flags name, as a :class:`~prismatic.eval.libero.policy.LiberoPolicy`."""
    from prismatic.eval.libero.policy import EvalPolicyAdapter

    if args.policy_url:
        from prismatic.eval.policies import RemotePolicy

        return EvalPolicyAdapter(RemotePolicy(args.policy_url, api_key=args.api_key, max_concurrency=1))
    import torch

    from prismatic.eval.libero.policy import load_in_process_policy

    if args.threads > 0:
        torch.set_num_threads(args.threads)
    device = ("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device
    dtype = {"fp32": torch.float32, "bf16": torch.bfloat16}.get(args.dtype)
    if dtype is None:
        dtype = torch.bfloat16 if str(device).startswith("cuda") else torch.float32
    policy, crops = load_in_process_policy(args.checkpoint, dtype=dtype, device=device)
    if args.center_crop is None:  # the flag wins over the checkpoint's settings
        args.center_crop = crops
    return policy


def main(argv: list[str] | None = None) -> dict[str, Any] | None:
    args = parse_args(argv)
    from prismatic.eval.libero.evaluate import evaluate_suite, parse_tasks
    from prismatic.eval.libero.results import format_summary
    from prismatic.eval.libero.suites import LiberoSuite, suite_names

    if args.list_suites:
        print("\n".join(suite_names()))
        return None
    LiberoSuite(args.suite)  # an unknown suite fails before a model loads
    from prismatic.eval.libero.policy import resolve_protocol

    policy = load_policy(args)
    try:
        protocol = resolve_protocol(policy, args.suite, center_crop=args.center_crop,
                                    execute_steps=args.execute_steps, unnorm_key=args.unnorm_key,
                                    gripper=args.gripper, max_steps=args.max_steps,
                                    **({} if args.camera_size is None else {"camera_size": args.camera_size}))
        print("protocol:", json.dumps(protocol.to_dict()), file=sys.stderr)
        run = None
        if args.wandb:
            import wandb

            run = wandb.init(project=args.wandb_project, entity=args.wandb_entity,
                             name=f"EVAL-{args.suite}-{args.out.name}", config=protocol.to_dict())
        inits = None if args.init_states is None else parse_tasks(args.init_states, 10**6)
        summary = evaluate_suite(policy, protocol, args.out, tasks=args.tasks, trials=args.trials, video=args.video,
                                 wandb_run=run, progress=not args.no_progress, init_states=inits)
        if run is not None:
            run.finish()
    finally:
        policy.close()
    print(format_summary(summary, args.suite))
    return summary


if __name__ == "__main__":
    from prismatic.eval.libero.suites import LiberoUnavailableError

    try:
        main()
    except (ValueError, LiberoUnavailableError) as exc:  # these name their fix: no traceback for them
        sys.exit(f"error: {exc}")
