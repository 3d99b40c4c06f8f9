"""The GPU check's settings, rows and report: each row is printed (a Markdown table line on stdout) and written to
the JSON file the moment it is measured, so a check killed by its time limit loses no finished row."""

from __future__ import annotations

import dataclasses
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import torch

from prismatic.bench import memory

#: every part, in the order of a full run: the trainer and the eager paths first, the compiled ones last
PARTS = ("trainer", "qlora", "lora", "inference", "quantized", "serve", "compiled")
#: parts that exist but are not in the default run
OPTIONAL_PARTS = ("fsdp",)


@dataclass
class Settings:
    model_id: str = memory.MODEL_7B
    device: str = "cuda"
    out: Path = Path("gpu_check_out")
    lora_rank: int = 32
    lora_batch: int = 8
    fsdp_batch: int = 8
    fsdp_layers: int | None = None  # None: the most that fit
    steps: int = 5
    warmup: int = 2
    latency_iters: int = 10
    latency_warmup: int = 3
    latency_batches: tuple[int, ...] = (1, 8)
    text_tokens: int = memory.TEXT_TOKENS
    fit_fraction: float = 0.85
    budget_s: float = 420.0
    #: the trainer part's steps: half before the save, half after --resume
    trainer_steps: int = 20
    serve_requests: int = 24
    parts: tuple[str, ...] = PARTS


@dataclass
class Row:
    part: str
    what: str
    speed: str = "-"
    peak: float | None = None
    predicted: float | None = None
    note: str = ""
    seconds: float | None = None  # the part's wall time so far when the row was made


class NotRun(Exception):
    """Raised by a part that cannot run here; the driver reports the part as not run, with this reason."""


def error_text(exc: BaseException) -> str:
    first = (str(exc).strip().splitlines() or [""])[0]
    return f"ERROR {type(exc).__name__}: {first[:240]}".replace("|", "/")


def is_out_of_memory(exc: BaseException) -> bool:
    """A full device however it is reported: ``torch.OutOfMemoryError``, or a ``RuntimeError`` from NCCL, cuBLAS or
    the CUDA runtime."""
    if isinstance(exc, torch.OutOfMemoryError):
        return True
    text = str(exc).lower()
    return isinstance(exc, RuntimeError) and any(s in text for s in ("out of memory", "alloc_failed", "cuda_error_oom"))


def machine(device: torch.device) -> str:
    if device.type == "cuda":
        props = torch.cuda.get_device_properties(device)
        what = f"{torch.cuda.get_device_name(device)}, {props.total_memory / 2**30:.1f} GiB, CUDA {torch.version.cuda}"
    else:
        what = f"CPU {platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads"
    return f"{what}; torch {torch.__version__}"


def _gb(v: float | None) -> str:
    return f"{v / memory.GB:,.2f}" if v is not None else "-"


def row_line(r: Row) -> str:
    return f"| {r.part} | {r.what} | {r.speed} | {_gb(r.peak)} | {_gb(r.predicted)} | {r.note} |"


@dataclass
class Report:
    """The table so far: :meth:`add` prints a row at once and rewrites the JSON file (atomically)."""

    s: Settings
    json_path: Path | None
    stream: TextIO = sys.stdout
    rows: list[Row] = field(default_factory=list)
    not_run: dict[str, str] = field(default_factory=dict)
    interrupted: str | None = None
    started: float = field(default_factory=time.time)

    def header(self) -> None:
        device = torch.device(self.s.device)
        kind = "max_memory_allocated" if device.type == "cuda" else "process peak RSS, not comparable"
        print(f"GPU check: {machine(device)}; model `{self.s.model_id}` with random weights", "",
              f"| part | what ran | speed | peak memory GB ({kind}) | predicted GB (bench_memory) | note |",
              "|---|---|---|---|---|---|", sep="\n", file=self.stream, flush=True)
        self.write()

    def add(self, row: Row) -> None:
        self.rows.append(row)
        print(row_line(row), file=self.stream, flush=True)
        self.write()

    def skip(self, part: str, why: str) -> None:
        """A part that did not run: a row saying why, and an entry in ``not_run``."""
        self.not_run[part] = why
        self.add(Row(part, "-", note=f"not run: {why}"))

    def finish(self) -> None:
        """The closing lines: which parts did not run, and whether the table is partial."""
        if self.interrupted:
            print(f"\nPARTIAL TABLE: interrupted during part '{self.interrupted}' after "
                  f"{time.time() - self.started:.0f} s; {len(self.rows)} rows above", file=self.stream)
        if self.not_run:
            print("\nNot run: " + "; ".join(f"{p} ({why})" for p, why in self.not_run.items()), file=self.stream)
        self.stream.flush()
        self.write(finished=True)

    def write(self, finished: bool = False) -> None:
        if self.json_path is None:
            return
        from prismatic.util.jsonable import write_json_atomic

        write_json_atomic(self.json_path, {
            "machine": machine(torch.device(self.s.device)), "model": self.s.model_id, "started": self.started,
            "finished": finished, "interrupted": self.interrupted, "not_run": self.not_run,
            "rows": [dataclasses.asdict(r) for r in self.rows]})
