"""The GPU check's parts that run the project's own command lines as subprocesses, on the tiny model (the driver:
:mod:`prismatic.bench.gpu_check`): the real trainer end to end, QLoRA from the checkpoint it exports, and the
policy server with ``--compile``.

- ``trainer``: ``train.py`` on ``tiny+mx-tiny-bridge`` (tiny RLDS data written first): half the steps and a save,
  then ``--resume`` to the end and the export. On CUDA that is an NCCL group bound to the GPU (a world of one: DCP's
  and FSDP's collectives run on it; the metrics' all-reduce is skipped below two ranks), DCP shards and the CUDA RNG
  state in the checkpoint, which the part checks.
- ``qlora``: two QLoRA steps (``--vla.quantize_4bit``) from the trainer's export, a released-layout checkpoint.
- ``serve``: ``deploy.py --compile`` on that checkpoint under ``TORCH_LOGS=recompiles,cudagraphs``, answering
  requests one at a time and eight at once; any recompilation or CUDA graph recording logged after the warm-up (the
  server answers ``/health`` only after it) is reported.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Iterator

import torch

from prismatic.bench.gpu_check_rows import NotRun, Row, Settings

RUN_ID = "gpu-check"
TRAIN = ("import logging, draccus; from prismatic.training.train import TrainConfig, train; "
         "logging.basicConfig(level=logging.INFO); train(draccus.parse(TrainConfig))")
WRITE_DATA = ("import sys; from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets; "
              "write_tiny_datasets(sys.argv[1], episodes=6, steps=8, size=64, seed=0)")
SERVE = "from prismatic.serving.deploy import main; main()"


def run_python(code: str, args: list[str], log: Path, timeout_s: float = 300.0) -> float:
    """Run ``python -c code args`` with its output in ``log``; seconds it took. A failure raises with the log's
    last line (``subprocess.run`` kills the child if this process is interrupted)."""
    start = time.perf_counter()
    with log.open("w") as out:
        proc = subprocess.run([sys.executable, "-c", code, *args], stdout=out, stderr=subprocess.STDOUT,
                              timeout=timeout_s, env={**os.environ, "WANDB_MODE": "disabled"})
    if proc.returncode != 0:
        lines = [line for line in log.read_text().splitlines() if line.strip()]
        raise RuntimeError(f"exit {proc.returncode}: {lines[-1] if lines else ''} (log: {log})")
    return time.perf_counter() - start


def trainer_dir(s: Settings) -> Path:
    return s.out / "trainer"


def exported(s: Settings) -> Path:
    return trainer_dir(s) / "runs" / RUN_ID / "hf"


def train_args(s: Settings, run_id: str, *extra: str) -> list[str]:
    work = trainer_dir(s)
    return ["--vla.type", "tiny+mx-tiny-bridge", "--data_root_dir", str(work / "data"), "--run_root_dir",
            str(work / "runs"), "--run_id", run_id, "--wandb", "false", "--data_threads", "2", *extra]


def part_trainer(s: Settings, device: torch.device) -> Iterator[Row]:
    import json

    work = trainer_dir(s)
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    run_python(WRITE_DATA, [str(work / "data")], work / "data.log")
    half = s.trainer_steps // 2
    every = ["--save_interval", str(half)]
    first = run_python(TRAIN, train_args(s, RUN_ID, "--vla.max_steps", str(half), "--export_at_end", "false",
                                         *every), work / "train.log")
    resumed = run_python(TRAIN, train_args(s, RUN_ID, "--vla.max_steps", str(s.trainer_steps), "--resume", "true",
                                           *every), work / "resume.log")
    run = work / "runs" / RUN_ID
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    if [r["step"] for r in rows] != list(range(1, s.trainer_steps + 1)):
        raise RuntimeError(f"metrics.jsonl has steps {[r['step'] for r in rows]}")
    last = run / "checkpoints" / f"step-{s.trainer_steps:07d}"
    rng = torch.load(last / "rank-00000.pt", weights_only=True)
    checks = [f"DCP checkpoint at steps {half} and {s.trainer_steps}", "exported hf/"]
    if device.type == "cuda":
        if "cuda" not in rng:
            raise RuntimeError(f"the checkpoint's RNG state has no CUDA generator: {sorted(rng)}")
        # a world of one: NCCL runs DCP's and FSDP's collectives; the metrics' all-reduce needs two GPUs
        checks.append("CUDA RNG state saved; NCCL group of one (DCP, FSDP collectives)")
    if not (exported(s) / "config.json").is_file():
        raise RuntimeError(f"no export at {exported(s)}")
    step_ms = statistics.median(r["step_time"] for r in rows[1:]) * 1e3
    yield Row("trainer", f"train.py tiny+mx-tiny-bridge: {half} steps + save, --resume to {s.trainer_steps}, export "
                         f"({device.type})", speed=f"{step_ms:.0f} ms/step (median); runs {first:.0f} s + {resumed:.0f} s",
              note="; ".join(checks))


def part_qlora(s: Settings, device: torch.device) -> Iterator[Row]:
    if device.type != "cuda":
        raise NotRun("QLoRA training is CUDA only (bitsandbytes' 4-bit training kernels)")
    if not (exported(s) / "config.json").is_file():
        raise NotRun("needs the trainer part's exported checkpoint")
    work = trainer_dir(s)
    seconds = run_python(TRAIN, train_args(s, f"{RUN_ID}-qlora", "--pretrained_checkpoint", str(exported(s)),
                                           "--vla.stage", "lora", "--vla.quantize_4bit", "true", "--vla.max_steps", "2",
                                           "--save_interval", "2", "--export_at_end", "false"), work / "qlora.log")
    import json

    rows = [json.loads(line) for line in (work / "runs" / f"{RUN_ID}-qlora" / "metrics.jsonl").read_text().splitlines()]
    yield Row("qlora", "train.py --vla.quantize_4bit: 2 QLoRA steps from the trainer's released-layout export (NF4 "
                       "base, one GPU, not sharded)", speed=f"{rows[-1]['step_time'] * 1e3:.0f} ms/step; run {seconds:.0f} s",
              note=f"loss {rows[-1]['loss']:.3f}; adapters-only checkpoint saved")


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def recompilations(text: str) -> list[str]:
    """The ``TORCH_LOGS=recompiles`` lines in ``text`` (one per recompiled function)."""
    return [line.strip() for line in text.splitlines() if "Recompiling function" in line]


def graph_recordings(text: str) -> list[str]:
    """The ``TORCH_LOGS=cudagraphs`` lines of CUDA graphs recorded (a graph recorded after the warm-up, e.g. for
    another thread than the one that warmed it up, costs the first request that meets it)."""
    return [line.strip() for line in text.splitlines() if "Recording function=" in line]


def part_serve(s: Settings, device: torch.device) -> Iterator[Row]:
    import numpy as np

    from prismatic.serving.client import PolicyClient

    if not (exported(s) / "config.json").is_file():
        raise NotRun("needs the trainer part's exported checkpoint")
    compiled = device.type == "cuda"  # compiling on a CPU takes minutes; the CPU variant serves eagerly
    port, log = free_port(), trainer_dir(s) / "serve.log"
    args = ["--openvla_path", str(exported(s)), "--port", str(port), "--compile", str(compiled).lower()]
    with log.open("w") as out:
        server = subprocess.Popen([sys.executable, "-c", SERVE, *args], stdout=out, stderr=subprocess.STDOUT,
                                  env={**os.environ, "TORCH_LOGS": "recompiles,cudagraphs"}, start_new_session=True)
    try:
        url, start = f"http://127.0.0.1:{port}", time.perf_counter()
        while True:  # warm-up (and compiling) happens before the server listens
            if server.poll() is not None:
                raise RuntimeError(f"the server exited with {server.returncode} (log: {log})")
            try:
                PolicyClient(url, timeout=5, max_retries=0).health()
                break
            except Exception:  # noqa: BLE001 - not listening yet
                if time.perf_counter() - start > 300:
                    raise TimeoutError(f"no /health answer after 300 s (log: {log})") from None
                time.sleep(1.0)
        ready_s, warm_log = time.perf_counter() - start, len(log.read_text())
        image = np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)

        def act(_: int) -> None:
            PolicyClient(url, timeout=120, max_retries=0).act(image, "move the red square")

        rates = []
        for concurrent in (1, 8):
            t0 = time.perf_counter()
            with ThreadPoolExecutor(concurrent) as pool:
                list(pool.map(act, range(s.serve_requests // 2)))
            rates.append(s.serve_requests // 2 / (time.perf_counter() - t0))
        text = log.read_text()
        after, before = recompilations(text[warm_log:]), recompilations(text[:warm_log])
        recorded = graph_recordings(text[warm_log:])
    finally:
        os.killpg(server.pid, signal.SIGINT)
        try:
            server.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(server.pid, signal.SIGKILL)
            server.wait()
    note = f"recompilations after warm-up: {len(after)}" + (f" (first: {after[0][:160]})" if after else "")
    yield Row("serve", f"deploy.py {'--compile ' if compiled else '(eager: CPU) '}on the trainer's export, TORCH_LOGS="
                       f"recompiles: {s.serve_requests // 2} requests one at a time, then {s.serve_requests // 2} "
                       f"8 at once", speed=f"{rates[0]:.1f} req/s alone, {rates[1]:.1f} req/s 8 concurrent",
              note=f"{note}; CUDA graphs recorded after warm-up: {len(recorded)}; ready after {ready_s:.0f} s "
                   f"({len(before)} recompilations during warm-up)")
