"""The prepared first GPU run (``bash scripts/gpu_check.sh``): timed parts, one Markdown table, under 8 minutes on
one H100.

Parts, in order (the compiled ones last, at batch 1 only): ``trainer`` (the real ``train.py`` on the tiny config:
save, ``--resume``, export; NCCL, DCP, CUDA RNG state), ``qlora`` (QLoRA steps from that export), ``lora`` (the
7B-shaped LoRA r=32 step: memory, step time, MFU), ``inference`` (7B-shaped bf16 ``predict_action`` at batch 1 and
8: greedy, ``generate``, static cache, in Hz beside the bandwidth limit), ``quantized`` (bitsandbytes int8 / NF4),
``serve`` (``deploy.py --compile`` under concurrent requests, recompilations and CUDA graph recordings after
warm-up) and ``compiled`` (``predict_action(compile=True)``, one batch size and prompt length, so one compile).
``--parts fsdp`` adds a full fine-tuning step. The 7B parts: :mod:`prismatic.bench.gpu_check_model`; the subprocess ones:
:mod:`prismatic.bench.gpu_check_runs`.

Each row is printed the moment it is measured and the JSON file (``--out``/gpu_check.json) rewritten with it, so
nothing finished is lost to the time limit; SIGINT (``gpu_check.sh``'s ``timeout``) or SIGTERM ends the running
part, and the driver prints the partial table's closing lines. A part that errors gets a row saying so and the next
part runs; one that cannot run here (QLoRA on a CPU, say) or that the time budget leaves out is listed as not run,
with the reason. ``--device cpu --tiny`` runs the same code on ``tiny-dinosiglip+tiny-llama`` on the CPU
(``tests/bench/test_gpu_check.py``).
"""

from __future__ import annotations

import argparse
import gc
import signal
import time
from pathlib import Path
from typing import Any, Callable, Iterable

import torch

from prismatic.bench import memory
from prismatic.bench.gpu_check_rows import OPTIONAL_PARTS, PARTS, NotRun, Report, Row, Settings, error_text


def runners() -> dict[str, Callable[[Settings, torch.device], Iterable[Row]]]:
    from prismatic.bench import gpu_check_model as model
    from prismatic.bench import gpu_check_runs as runs

    return {"trainer": runs.part_trainer, "qlora": runs.part_qlora, "lora": model.part_lora,
            "fsdp": model.part_fsdp, "inference": model.part_inference, "quantized": model.part_quantized,
            "serve": runs.part_serve, "compiled": model.part_compiled}


def init_group(device: torch.device) -> None:
    """A process group of one (FSDP2 needs one): nccl on CUDA, gloo on the CPU."""
    import torch.distributed as dist

    if not dist.is_initialized():
        bind = {"device_id": device} if device.type == "cuda" else {}
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo", store=dist.HashStore(), rank=0,
                                world_size=1, **bind)


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def run(s: Settings, report: Report, log: Callable[..., Any] = print) -> Report:
    """Run ``s.parts`` in order, each row into ``report`` as it comes; stops at the first interrupt."""
    device = torch.device(s.device if s.device != "cuda" else f"cuda:{torch.cuda.current_device()}")
    if device.type == "cuda":
        from prismatic.util.cuda_setup import configure_cuda

        configure_cuda()
    init_group(device)
    started = time.perf_counter()
    parts = runners()
    for i, part in enumerate(s.parts):
        elapsed = time.perf_counter() - started
        if elapsed > s.budget_s:
            for rest in s.parts[i:]:
                report.skip(rest, f"the time budget: {elapsed:.0f} s of {s.budget_s:.0f} s used")
            break
        t0 = time.perf_counter()
        try:
            for row in parts[part](s, device):
                row.seconds = time.perf_counter() - t0
                report.add(row)
        except KeyboardInterrupt:
            report.interrupted = part
            report.add(Row(part, "-", note=f"interrupted after {time.perf_counter() - t0:.0f} s (time limit)"))
            for rest in s.parts[i + 1:]:
                report.not_run[rest] = "interrupted before it started"
            break
        except NotRun as why:
            report.skip(part, str(why))
        except Exception as exc:  # noqa: BLE001 - the row reports it, the next part runs
            report.add(Row(part, "-", note=error_text(exc), seconds=time.perf_counter() - t0))
        gc.collect()
        if device.type == "cuda":
            torch.cuda.empty_cache()
        log(f"# {part}: {time.perf_counter() - t0:.0f} s", flush=True)
    return report


def parse(argv: list[str] | None = None) -> Settings:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--tiny", action="store_true", help=f"{memory.TINY_MODEL} instead of the 7B")
    parser.add_argument("--model", default=None)
    parser.add_argument("--parts", default=",".join(PARTS), help=f"of {', '.join(PARTS + OPTIONAL_PARTS)}")
    parser.add_argument("--out", type=Path, default=Path("gpu_check_out"), help="gpu_check.json and the runs' files")
    parser.add_argument("--fsdp-layers", type=int, default=None, help="LLM layers of the FSDP part (default: fit)")
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--latency-iters", type=int, default=10)
    parser.add_argument("--trainer-steps", type=int, default=20)
    parser.add_argument("--budget-s", type=float, default=420.0, help="start no part after this many seconds")
    args = parser.parse_args(argv)
    parts = tuple(p for p in args.parts.split(",") if p)
    unknown = sorted(set(parts) - set(PARTS + OPTIONAL_PARTS))
    if unknown:
        parser.error(f"unknown parts {unknown}; choose from {PARTS + OPTIONAL_PARTS}")
    model_id = args.model or (memory.TINY_MODEL if args.tiny else memory.MODEL_7B)
    return Settings(model_id=model_id, device=args.device, out=args.out, fsdp_layers=args.fsdp_layers,
                    steps=args.steps, latency_iters=args.latency_iters, trainer_steps=args.trainer_steps,
                    budget_s=args.budget_s, parts=parts)


def main(argv: list[str] | None = None) -> None:
    import sys

    s = parse(argv)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    # SIGINT (gpu_check.sh's time limit) must raise KeyboardInterrupt even where it was inherited ignored: a
    # process started in the background by a non-interactive shell (nohup ... &, CI runners) ignores SIGINT,
    # and Python then installs no handler, so the limit would pass unnoticed and the run hang on.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if s.device == "cpu":
        torch.set_num_threads(1)
    report = Report(s, s.out / "gpu_check.json")
    report.header()
    try:
        run(s, report, log=lambda *a, **k: print(*a, file=sys.stderr, **k))
    except KeyboardInterrupt:  # outside a part: while starting, or between two parts
        report.interrupted = report.interrupted or "none (between parts)"
    finally:
        report.finish()


if __name__ == "__main__":
    main()
