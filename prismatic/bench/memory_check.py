"""Checks :mod:`prismatic.bench.memory`'s arithmetic on the tiny configs by measurement: rank 0's start-up (RSS
deltas, each case in a fresh subprocess) and the bytes of DCP checkpoints written by the trainer."""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import io
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from prismatic.bench.memory import (
    TINY_MODEL,
    analyze,
    checkpoint_bytes,
    named_config,
    rank0_startup,
)
from prismatic.util.rss import peak_rss_bytes, reset_peak_rss, status_bytes


# === Measuring the tiny config ===
def _measure(fn: Callable[[], Any]) -> dict[str, Any]:
    """RSS deltas of ``fn()`` in this process, its result kept alive: ``anon`` and ``file`` (file-backed pages, e.g.
    a memory-mapped checkpoint) held after it, and the ``peak`` of the total (``VmHWM``; None if not resettable)."""
    gc.collect()
    base = {k: status_bytes(k) for k in ("VmRSS", "RssAnon", "RssFile")}
    ok = reset_peak_rss()
    result = fn()
    held = {k: status_bytes(k) - v for k, v in base.items()}
    peak = peak_rss_bytes() - base["VmRSS"]
    del result
    return {"peak": peak if ok else None, "held": held["VmRSS"], "anon": held["RssAnon"], "file": held["RssFile"]}


def _touch(state: dict[str, Any]) -> None:
    """Read every byte of every tensor, as the broadcast does (pages of a memory-mapped checkpoint become resident)."""
    import torch

    for tensor in state.values():
        if tensor.numel():
            tensor.detach().reshape(-1).view(torch.uint8).max()


def _child_rank0(job: dict[str, Any]) -> dict[str, Any]:
    """Rank 0's start-up (``starting_weights`` + the stage's dtypes + ``state_dict``) in this fresh process."""
    import torch

    from prismatic.conf.vla import VLAConfig
    from prismatic.models.checkpoint import load_checkpoint
    from prismatic.models.materialize import build_vla
    from prismatic.training.model_init import starting_weights, with_stage

    torch.set_num_threads(1)
    config = named_config(job["model"])
    vla = dataclasses.replace(VLAConfig.named("tiny+mx-tiny-bridge"), stage=job["stage"], lora_rank=job["lora_rank"])
    frozen = {"bf16": torch.bfloat16, "fp32": torch.float32}[job["frozen_dtype"]]
    with_stage(build_vla(config, device="meta"), vla, frozen)  # warm up: imports, lazy modules, peft
    case = job["case"]

    def run() -> Any:
        if case == "meta":
            return with_stage(build_vla(config, device="meta"), vla, frozen)
        if case == "fp32-build":
            model = starting_weights(vla, None, config)
        else:
            model, _ = load_checkpoint(job["checkpoint"], dtype=torch.bfloat16)
        model = with_stage(model, vla, None)  # as the trainer: loaded dtypes kept, the shards cast
        state = model.state_dict()
        _touch(state)
        return model, state

    return _measure(run)


def _child_save_release(job: dict[str, Any]) -> dict[str, Any]:
    """A random-weight checkpoint of ``job['model']`` in the released layout, in bf16 (as the release ships)."""
    import torch

    from prismatic.conf.models import ModelConfig
    from prismatic.models.checkpoint import save_checkpoint
    from prismatic.models.materialize import build_processor, build_tokenizer, build_vla

    config = named_config(job["model"])
    torch.manual_seed(0)
    model = build_vla(config).to(torch.bfloat16)
    model.config.dtype = torch.bfloat16
    processor = build_processor(config, build_tokenizer(ModelConfig.named(TINY_MODEL)))
    save_checkpoint(model.eval(), processor, job["out"], overwrite=True)
    return {"out": job["out"]}


def _child_train(job: dict[str, Any]) -> dict[str, Any]:
    """The trainer (``vla_scripts/train.py``'s ``train``) for ``max_steps`` steps with a save at the end."""
    from prismatic.conf.vla import VLAConfig
    from prismatic.training.train import TrainConfig, train

    vla = dataclasses.replace(VLAConfig.named(job["vla"]), max_steps=job["steps"], **job.get("overrides", {}))
    cfg = TrainConfig(vla=vla, data_root_dir=Path(job["data"]), run_root_dir=Path(job["runs"]), run_id=job["run_id"],
                      wandb=False, data_threads=1, torch_threads=1, save_interval=job["steps"], export_at_end=False,
                      pretrained_checkpoint=Path(job["pretrained"]) if job.get("pretrained") else None)
    run_dir = train(cfg)
    dcp_dir = run_dir / "checkpoints" / f"step-{job['steps']:07d}" / "dcp"
    files = {p.name: p.stat().st_size for p in dcp_dir.iterdir() if p.is_file()}
    from torch.distributed.checkpoint import FileSystemReader

    metadata = FileSystemReader(str(dcp_dir)).read_metadata()
    model_tensors = sum(1 for k in metadata.state_dict_metadata if k.startswith("model."))
    return {"dcp": str(dcp_dir), "files": files, "model_tensors": model_tensors}


CHILDREN = {"rank0": _child_rank0, "save-release": _child_save_release, "train": _child_train}


def run_child(job: dict[str, Any], timeout: float = 900) -> dict[str, Any]:
    """``job`` in a fresh ``python -m prismatic.bench.memory_check`` process; its last stdout line is the JSON result."""
    env = {**os.environ, "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1", "TF_CPP_MIN_LOG_LEVEL": "3",
           "TOKENIZERS_PARALLELISM": "false"}
    out = subprocess.run([sys.executable, "-m", "prismatic.bench.memory_check", json.dumps(job)], capture_output=True,
                         text=True, env=env, timeout=timeout)
    if out.returncode != 0:
        raise RuntimeError(f"{job['kind']} {job.get('case', '')} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def check_tiny(work_dir: Path, models: Sequence[str] = (TINY_MODEL, "tiny-wide"), lora_rank: int = 32,
               train: bool = True, log: Callable[..., Any] = print) -> str:
    """Predicted vs measured on the tiny configs: rank 0's start-up (RSS deltas, each case in a fresh process) and
    the bytes of the DCP checkpoints the trainer writes. Returns two Markdown tables."""
    from prismatic.conf.vla import VLAConfig

    work_dir = Path(work_dir)
    def mb(v: float | None) -> str:
        return f"{v / 1e6:,.2f}" if v is not None else "n/a"

    def ratio(m: float | None, p: float | None) -> str:
        return f"{m / p:.2f}" if m is not None and p else "-"

    start_rows = ["| model | rank 0's start-up (starting_weights or load_checkpoint, with_stage, state_dict, every "
                  "byte read) | predicted anonymous MB | measured (RssAnon delta) | measured / predicted | predicted "
                  "file-backed MB (mmapped checkpoint) | measured (RssFile delta) | predicted peak MB (+ t_max) | "
                  "measured (VmHWM delta) |", "|---|---|---|---|---|---|---|---|---|"]
    for model in models:
        config = named_config(model)
        fp32 = analyze(model, "full", frozen_dtype="fp32", config=config)
        bf16 = analyze(model, "full", frozen_dtype="bf16", config=named_config(model))
        lora = analyze(model, "lora", lora_rank, frozen_dtype="bf16", config=named_config(model))
        release = work_dir / f"release-{model}"
        run_child({"kind": "save-release", "model": model, "out": str(release)})
        job = {"kind": "rank0", "model": model, "lora_rank": lora_rank, "checkpoint": str(release)}
        cases = [("fp32-build", "full", "fp32", rank0_startup(fp32, "fp32-build"), "4N | 0",
                  "pretraining: fp32 build"),
                 ("release", "full", "bf16", rank0_startup(bf16, "release-bf16"), "0 | 2N",
                  "full FT from the bf16 release"),
                 ("release", "lora", "bf16", rank0_startup(lora, "release-bf16"), "4A | 2N",
                  f"LoRA r={lora_rank} from the bf16 release"),
                 ("meta", "full", "bf16", {"anon": 0.0, "file": 0.0, "peak": 0.0}, "0 | 0",
                  "other ranks: meta skeleton + stage")]
        for case, stage, frozen, pred, formula, what in cases:
            got = run_child({**job, "case": case, "stage": stage, "frozen_dtype": frozen})
            f_anon, f_file = formula.split(" | ")
            start_rows.append(f"| {model} | {what} | {mb(pred['anon'])} ({f_anon}) | {mb(got['anon'])} | "
                              f"{ratio(got['anon'], pred['anon'])} | {mb(pred['file'])} ({f_file}) | "
                              f"{mb(got['file'])} | {mb(pred['peak'])} | {mb(got['peak'])} |")
            log(start_rows[-1], flush=True)
    out = "\n".join(start_rows)
    if not train:
        return out

    from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets

    data = work_dir / "data"
    with contextlib.redirect_stdout(io.StringIO()):  # tfds reports each dataset it writes on stdout
        write_tiny_datasets(data, 4, 6, 64, 0)
    if not (work_dir / f"release-{TINY_MODEL}").is_dir():
        run_child({"kind": "save-release", "model": TINY_MODEL, "out": str(work_dir / f"release-{TINY_MODEL}")})
    dcp_rows = ["| run (2 steps, save at step 2) | predicted tensor bytes (formula) | measured .distcp bytes | "
                "measured / predicted | framing per saved tensor (bytes) | .metadata bytes |",
                "|---|---|---|---|---|---|"]
    runs = [("tiny+mx-tiny-bridge", "full FT, `tiny+mx-tiny-bridge` (fp32: no mixed precision)", None, False,
             "4N + 8T + 4 per tensor"),
            ("tiny+lora-tiny-bridge", f"LoRA r={lora_rank} from the bf16 checkpoint (adapters only)",
             str(work_dir / f"release-{TINY_MODEL}"), True, "12A + 4 per tensor")]
    for vla_type, what, pretrained, adapters_only, formula in runs:
        vla = VLAConfig.named(vla_type)
        frozen = "bf16" if vla.enable_mixed_precision_training else "fp32"
        a = analyze(TINY_MODEL, vla.stage, lora_rank, frozen_dtype=frozen)
        predicted = checkpoint_bytes(a, adapters_only=adapters_only)
        start = time.perf_counter()
        overrides = {"lora_rank": lora_rank} if vla.stage == "lora" else {}
        got = run_child({"kind": "train", "vla": vla_type, "steps": 2, "data": str(data),
                         "runs": str(work_dir / "runs"), "run_id": vla_type, "overrides": overrides,
                         "pretrained": pretrained})
        log(f"# {vla_type}: {time.perf_counter() - start:.0f} s", flush=True)
        distcp = sum(v for k, v in got["files"].items() if k.endswith(".distcp"))
        saved = (a.trainable_tensors if adapters_only else got["model_tensors"]) + 3 * a.trainable_tensors
        dcp_rows.append(f"| {what} | {predicted:,.0f} ({formula}) | {distcp:,} | {ratio(distcp, predicted)} | "
                        f"{(distcp - predicted) / saved:,.0f} | {got['files'].get('.metadata', 0):,} |")
        log(dcp_rows[-1], flush=True)
    return out + "\n\n" + "\n".join(dcp_rows)


def _child_main(job: dict[str, Any]) -> None:
    print(json.dumps(CHILDREN[job["kind"]](job)))


if __name__ == "__main__":  # the subprocess of run_child: python -m prismatic.bench.memory_check '{...}'
    _child_main(json.loads(sys.argv[1]))
