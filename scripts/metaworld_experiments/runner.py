"""An unattended, restartable runner of Meta-World quick-start variants on several seeds, and their results table.

Command line: ``scripts/run_metaworld_experiments.py``. Each (variant, seed) is one quick start (``python -m
prismatic.eval.metaworld.quickstart --out OUT/seed<S> --seed S`` plus the variant's flags,
:class:`~prismatic.eval.metaworld.variants.QuickstartVariant`) in its own process, logged to
``OUT/logs/<variant>_seed<S>.log``. All variants of a seed share ``OUT/seed<S>``: the demonstrations
(``OUT/seed<S>/data``, collected by the first variant to run), the held-out goals and the baselines; each trains
its own ``runs/<run>`` and writes its own ``results_<variant>.json``. After a successful quick start the runner
times the trained checkpoint (:mod:`prismatic.bench.policy_speed`: actions per second at batch 1 and 8, one torch
thread) and writes the record ``OUT/records/<variant>_seed<S>.json``::

    {"status": "ok" | "failed", "variant", "seed", "phase", "head", "action_chunk", "execute_steps", "inputs",
     "results": the quick start's results JSON, "speed": policy_speed's result, "wall_minutes", "log",
     "stage" and "error" (failed only), "finished_at"}

Restarting is safe and cheap: a (variant, seed) whose record says ``ok`` is skipped; one whose quick start had
finished (its results file exists) is only timed; a half-trained run resumes from its last checkpoint (the quick
start passes ``--resume``); collected demonstrations are reused. A failure (non-zero exit, time-out, failed timing)
is recorded with the tail of its log and the runner goes on with the next; the next start retries it. A lock
(``OUT/runner.lock``) keeps two runners off one folder, and ``OUT/runner_settings.json`` keeps a folder to one set
of quick-start settings (so ``--quick`` numbers never land in a table of full runs). After every (variant, seed)
the table ``OUT/table_<phase>.md`` is rewritten from the records, so it is current even while the runner works.

With ``jobs > 1`` that many quick starts run at once: first the first variant of every seed, then the seeds' other
variants as workers free up. QuickstartVariants of one seed may run side by side (three trainer seeds of one recipe,
``-ts8``, ``-ts9``, ``-ts10``): the quick start collects a folder's demonstrations under a lock, so one of them
collects and the others wait for it and reuse them. Every quick start gets ``cores / jobs`` torch threads
(``OMP_NUM_THREADS``) unless the caller set it: on 2 cores, three runs as three one-thread processes keep both cores
busy through the phases a single run leaves half idle (collection, evaluation), at the price of slower single runs.

Phases follow the seed protocol of ``docs/results.md``: ``validation`` runs on seeds 100-102 only (every choice
is made there; one seed per variant is the default), ``test`` on seeds 0-2 only (the chosen configuration, reported
as it comes out).
"""

from __future__ import annotations

import datetime
import fcntl
import json
import os
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Optional, Sequence

from metaworld_experiments.named_variants import VALIDATION_GRID
from metaworld_experiments.table import format_table

from prismatic.eval.metaworld.variants import QuickstartVariant
from prismatic.util.jsonable import write_json_atomic

VALIDATION_SEEDS = (100, 101, 102)
TEST_SEEDS = (0, 1, 2)
PHASE_SEEDS = {"validation": VALIDATION_SEEDS, "test": TEST_SEEDS}
#: How the runner starts a quick start: its module entry point, in this interpreter.
QUICKSTART_COMMAND = (sys.executable, "-m", "prismatic.eval.metaworld.quickstart")
DEFAULT_TIMEOUT_H = 4.0  # one variant: about 25-40 min on 2 cores; a hang is killed after this
LOG_TAIL_CHARS = 3000

Measure = Callable[[Path, QuickstartVariant], dict]


def validation_grid() -> list[QuickstartVariant]:
    """The six validation variants, tokens head first (``named_variants.VALIDATION_GRID``)."""
    return list(VALIDATION_GRID)


def check_seeds(phase: str, seeds: Sequence[int]) -> None:
    """A ``ValueError`` unless every seed belongs to ``phase`` (validation: 100-102, test: 0-2)."""
    if phase not in PHASE_SEEDS:
        raise ValueError(f"unknown phase {phase!r}; use one of {sorted(PHASE_SEEDS)}")
    wrong = [s for s in seeds if s not in PHASE_SEEDS[phase]]
    if wrong or not seeds:
        raise ValueError(f"the {phase} phase runs on seeds {list(PHASE_SEEDS[phase])} only (docs/results.md), got "
                         f"{list(seeds)}")


def default_measure(checkpoint: Path, variant: QuickstartVariant) -> dict:
    """Actions per second of ``checkpoint`` at batch 1 and 8, one torch thread, in a fresh process."""
    from prismatic.bench.policy_speed import measure_in_subprocess

    return measure_in_subprocess(checkpoint, batch_sizes=[1, 8], threads=1, iters=20, warmup=3,
                                 executed_per_query=variant.execute_steps or variant.chunk)


class _Log:
    """Lines with a time stamp, to ``OUT/runner.log`` and to stdout."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __call__(self, message: str) -> None:
        line = f"{datetime.datetime.now().isoformat(timespec='seconds')} {message}"
        print(line, flush=True)
        with open(self.path, "a") as f:
            f.write(line + "\n")


@contextmanager
def _exclusive(out: Path) -> Iterator[None]:
    """Hold ``OUT/runner.lock`` (released by the kernel if this process dies)."""
    with open(out / "runner.lock", "a+") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.seek(0)
            raise RuntimeError(f"another runner is working in {out} (pid {lock.read().strip() or '?'}); wait for it "
                               f"or use another --out") from None
        lock.truncate(0)
        lock.write(str(os.getpid()))
        lock.flush()
        yield


@contextmanager
def _sigterm_as_exit() -> Iterator[None]:
    """Turn SIGTERM (a scheduler stopping the runner) into ``SystemExit``, so the running quick start's process
    group is killed on the way out instead of being left running (main thread only; a no-op elsewhere)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum: int, frame: Any) -> None:
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _check_settings(out: Path, quickstart_args: Sequence[str]) -> None:
    """Keep ``out`` to one set of quick-start settings: a first run records them, later runs must match."""
    path = out / "runner_settings.json"
    settings = {"quickstart_args": list(quickstart_args)}
    if not path.is_file():
        path.write_text(json.dumps(settings, indent=2) + "\n")
        return
    recorded = json.loads(path.read_text())
    if recorded != settings:
        raise ValueError(f"{out} holds runs made with quick-start settings {recorded['quickstart_args']}, not "
                         f"{list(quickstart_args)}: their demonstrations and results would be mixed up; use another "
                         f"--out (or delete {path} if the settings differ only in form)")


#: The quick starts running now (several with ``jobs > 1``), so that stopping the runner takes them all down.
_RUNNING: set[subprocess.Popen] = set()
_RUNNING_LOCK = threading.Lock()


def _run_logged(cmd: Sequence[str], log_path: Path, timeout_s: float, env: Optional[Mapping[str, str]] = None
                ) -> int:
    """Run ``cmd`` in its own process group with stdout and stderr appended to ``log_path``; its exit code, or
    ``-9`` after killing the whole group (the trainer and server it started included) on time-out or interrupt."""
    with open(log_path, "a") as log:
        log.write(f"\n=== {datetime.datetime.now().isoformat(timespec='seconds')}: {' '.join(cmd)}\n")
        log.flush()
        proc = subprocess.Popen(list(cmd), stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})})
        with _RUNNING_LOCK:
            _RUNNING.add(proc)
        try:
            return proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            _kill_group(proc)
            log.write(f"\n=== killed after {timeout_s / 3600:.1f} h\n")
            return -9
        except BaseException:  # Ctrl-C / SIGTERM of the runner (_sigterm_as_exit): take the children down too
            _kill_group(proc)
            raise
        finally:
            with _RUNNING_LOCK:
                _RUNNING.discard(proc)


def _kill_running() -> None:
    with _RUNNING_LOCK:
        running = list(_RUNNING)
    for proc in running:
        _kill_group(proc)


def _kill_group(proc: subprocess.Popen) -> None:
    for sig, wait in ((signal.SIGTERM, 30), (signal.SIGKILL, 10)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=wait)
            return
        except subprocess.TimeoutExpired:
            continue


def _tail(path: Path, chars: int = LOG_TAIL_CHARS) -> str:
    try:
        return path.read_text(errors="replace")[-chars:]
    except OSError:
        return ""


def record_path(out: Path, variant: QuickstartVariant, seed: int) -> Path:
    """Where the record of (``variant``, ``seed``) is written."""
    return out / "records" / f"{variant.name}_seed{seed}.json"


def run_one(out: Path, variant: QuickstartVariant, seed: int, phase: str,
            quickstart: Sequence[str] = QUICKSTART_COMMAND, quickstart_args: Sequence[str] = (),
            measure: Measure = default_measure,
            timeout_s: float = DEFAULT_TIMEOUT_H * 3600, log: Callable[[str], None] = print,
            env: Optional[Mapping[str, str]] = None) -> dict[str, Any]:
    """Run (or finish) one (variant, seed) and write its record; see the module docstring. Never raises for a
    failure of the variant itself: the record says what failed."""
    start = time.perf_counter()
    seed_dir = out / f"seed{seed}"
    log_path = out / "logs" / f"{variant.name}_seed{seed}.log"
    results_path = seed_dir / f"results_{variant.name}.json"
    record: dict[str, Any] = {"variant": variant.name, "seed": seed, "phase": phase, "head": variant.head,
                              "action_chunk": variant.chunk, "execute_steps": variant.execute_steps,
                              "inputs": variant.inputs, "quickstart_args": list(quickstart_args), "log": str(log_path),
                              "torch_threads": (env or {}).get("OMP_NUM_THREADS") or os.environ.get("OMP_NUM_THREADS")}

    def failed(stage: str, error: str) -> dict[str, Any]:
        record.update(status="failed", stage=stage, error=error, log_tail=_tail(log_path),
                      wall_minutes=(time.perf_counter() - start) / 60,
                      finished_at=datetime.datetime.now().isoformat(timespec="seconds"))
        write_json_atomic(record_path(out, variant, seed), record)
        log(f"FAILED {variant.name} seed {seed} ({stage}): {error}; see {log_path}")
        return record

    if results_path.is_file():
        log(f"{variant.name} seed {seed}: the quick start had finished ({results_path.name}); timing it")
    else:
        seed_dir.mkdir(parents=True, exist_ok=True)
        cmd = [*quickstart, "--out", str(seed_dir), "--seed", str(seed), *variant.quickstart_args(), *quickstart_args]
        log(f"{variant.name} seed {seed}: running the quick start, log in {log_path}")
        code = _run_logged(cmd, log_path, timeout_s, env)
        if code != 0 or not results_path.is_file():
            why = f"exit code {code}" if code != -9 else f"killed after {timeout_s / 3600:.1f} h (or interrupted)"
            return failed("quickstart", why if code != 0 else f"exited 0 without writing {results_path}")
    results = json.loads(results_path.read_text())
    try:
        speed = measure(Path(results["checkpoint"]), variant)
    except Exception as e:  # noqa: BLE001 - recorded, and the runner goes on
        return failed("speed", f"{type(e).__name__}: {str(e)[-LOG_TAIL_CHARS:]}")
    record.update(status="ok", results=results, speed=speed, wall_minutes=(time.perf_counter() - start) / 60,
                  finished_at=datetime.datetime.now().isoformat(timespec="seconds"))
    write_json_atomic(record_path(out, variant, seed), record)
    log(f"done {variant.name} seed {seed}: mean success {results['mean_success_rate']:.0%}, "
        f"{results['train_minutes']:.1f} training minutes")
    return record


def run_experiments(out: str | os.PathLike, variants: Sequence[QuickstartVariant], seeds: Sequence[int], phase: str,
                    quickstart: Sequence[str] = QUICKSTART_COMMAND, *, quickstart_args: Sequence[str] = (),
                    measure: Measure = default_measure, timeout_s: float = DEFAULT_TIMEOUT_H * 3600,
                    jobs: int = 1) -> list[dict[str, Any]]:
    """Run every (variant, seed) not yet recorded as ``ok``, ``jobs`` at a time; returns all their records
    (seed-major) and writes ``OUT/table_<phase>.md``. ``quickstart`` is the command that starts the quick start
    (:data:`QUICKSTART_COMMAND`: ``python -m prismatic.eval.metaworld.quickstart``); ``quickstart_args`` go to
    every call (``--quick``, ``--tasks ...``)."""
    check_seeds(phase, seeds)
    variants = list({v.name: v for v in variants}.values())  # a name given twice runs once
    if not variants:
        raise ValueError("no variants to run")
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    out = Path(out).resolve()
    for sub in ("logs", "records"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    log = _Log(out / "runner.log")
    env = ({} if jobs == 1 or "OMP_NUM_THREADS" in os.environ
           else {"OMP_NUM_THREADS": str(max(1, (os.cpu_count() or 1) // jobs))})
    table_lock, stop = threading.Lock(), threading.Event()

    def run_pair(variant: QuickstartVariant, seed: int) -> Optional[dict[str, Any]]:
        if stop.is_set():
            return None
        path = record_path(out, variant, seed)
        if path.is_file() and json.loads(path.read_text()).get("status") == "ok":
            log(f"skipping {variant.name} seed {seed}: recorded in {path.name}")
            record = json.loads(path.read_text())
        else:
            record = run_one(out, variant, seed, phase, quickstart, quickstart_args, measure, timeout_s, log, env)
        with table_lock:
            write_table(out, phase, variants, seeds)
        return record

    with _exclusive(out), _sigterm_as_exit():
        _check_settings(out, quickstart_args)
        log(f"{phase}: {len(variants)} variant(s) x seeds {list(seeds)} in {out}"
            + (f", {jobs} quick starts at a time ({env.get('OMP_NUM_THREADS', 'the caller set OMP_NUM_THREADS')} torch "
               f"threads each)" if jobs > 1 else ""))
        if jobs == 1:
            done = [run_pair(variant, seed) for seed in seeds for variant in variants]
        else:
            pool = ThreadPoolExecutor(max_workers=jobs)
            try:  # every seed's first variant before the seeds' others: the seeds' collections start first
                order = [(seed, variants[0]) for seed in seeds] + [(s, v) for s in seeds for v in variants[1:]]
                futures = {(seed, v.name): pool.submit(run_pair, v, seed) for seed, v in order}
                done = [futures[seed, v.name].result() for seed in seeds for v in variants]
            except BaseException:  # stopped: no new quick starts, and the running ones go down with the runner
                stop.set()
                _kill_running()
                raise
            finally:
                pool.shutdown(wait=True)
        records = [r for r in done if r is not None]
        failed = [f"{r['variant']} seed {r['seed']}" for r in records if r["status"] != "ok"]
        log(f"{phase} finished: {len(records) - len(failed)} ok, {len(failed)} failed {failed or ''}; table in "
            f"{out / f'table_{phase}.md'}")
    return records


def write_table(out: Path, phase: str, variants: Sequence[QuickstartVariant], seeds: Sequence[int]) -> Path:
    """``OUT/table_<phase>.md`` from the records on disk (missing ones show as pending)."""
    records = []
    for variant in variants:
        for seed in seeds:
            path = record_path(out, variant, seed)
            records.append(json.loads(path.read_text()) if path.is_file()
                           else {"variant": variant.name, "seed": seed, "status": "pending"})
    table = format_table(records, {v.name: v for v in variants})
    path = out / f"table_{phase}.md"
    path.write_text(f"{phase} phase, seeds {list(seeds)}\n\n{table}\n")
    return path
