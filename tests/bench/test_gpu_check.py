"""The prepared GPU check (``scripts/gpu_check.sh`` -> ``prismatic.bench.gpu_check``) in its CPU mode: the same code
on the tiny model prints each row as it is measured, writes the JSON file as it goes, says which parts did not run
and why, and keeps its finished rows when the time limit interrupts a part; the shell script refuses to start
without a GPU."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}


def check_cmd(out: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "prismatic.bench.gpu_check", "--device", "cpu", "--tiny", "--out", str(out), *args]


def table_rows(stdout: str) -> list[str]:
    return [line for line in stdout.splitlines() if line.startswith("| ") and not line.startswith("| part")]


def part_of(row: str) -> str:
    return row.split(" | ")[0].strip("| ")


def test_cpu_tiny_mode_prints_a_row_for_every_part_and_writes_the_json(tmp_path) -> None:
    out = subprocess.run(check_cmd(tmp_path, "--parts", "lora,inference,compiled", "--steps", "1",
                                   "--latency-iters", "1"),
                         capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = out.stdout.strip().splitlines()
    assert lines[0].startswith("GPU check: CPU") and "tiny-dinosiglip+tiny-llama" in lines[0]
    rows = table_rows(out.stdout)
    # the bandwidth row, then greedy loop / generate / static cache at batch 1 and 8; compiled: CUDA only
    assert [part_of(r) for r in rows] == ["lora"] + ["inference"] * 7 + ["compiled"], out.stdout
    assert not any("ERROR" in row for row in rows), out.stdout
    assert "LoRA r=32, batch 8" in rows[0] and "steps/s" in rows[0] and "TFLOP/s model FLOPs" in rows[0]
    assert "bandwidth limit" in rows[1] and "ms per step" in rows[1]
    paths = [(False, False), (True, False), (False, True)]
    assert [("generate" in r, "static_cache=True" in r) for r in rows[2:8]] == paths * 2
    assert ["batch 1" in r for r in rows[2:8]] == [True] * 3 + [False] * 3
    assert all("ms (" in r and "of the bandwidth limit" in r for r in rows[2:8])
    assert "ms per decode step" in rows[2]
    assert "not run: compiling takes minutes on a CPU" in rows[8]
    assert "Not run: compiled (" in out.stdout and "PARTIAL" not in out.stdout
    report = json.loads((tmp_path / "gpu_check.json").read_text())
    assert report["finished"] and report["interrupted"] is None and list(report["not_run"]) == ["compiled"]
    assert [r["part"] for r in report["rows"]] == [part_of(r) for r in rows]


@pytest.mark.parametrize("sig", [signal.SIGINT, pytest.param(signal.SIGTERM, marks=pytest.mark.slow)])
def test_an_interrupted_part_keeps_its_finished_rows_and_prints_a_partial_table(tmp_path, sig) -> None:
    """gpu_check.sh's time limit sends SIGINT (a kill, SIGTERM): the rows finished so far, those of the interrupted
    part included, stay printed and in the JSON file, and the table says it is partial."""
    proc = subprocess.Popen(check_cmd(tmp_path, "--parts", "lora,inference,quantized", "--steps", "1",
                                      "--latency-iters", "100000"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, cwd=ROOT)
    seen = []
    try:
        for line in proc.stdout:  # rows arrive as they are measured
            seen.append(line)
            if "bandwidth limit" in line:  # the inference part's first row: the part is now in its first path
                break
        time.sleep(1.0)
        proc.send_signal(sig)
        rest, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    stdout = "".join(seen) + rest
    assert proc.returncode == 0, err[-3000:]
    rows = table_rows(stdout)
    assert [part_of(r) for r in rows] == ["lora", "inference", "inference"], stdout
    assert "steps/s" in rows[0] and "bandwidth limit" in rows[1] and "interrupted after" in rows[2]
    assert "PARTIAL TABLE: interrupted during part 'inference'" in stdout
    assert "Not run: quantized (interrupted before it started)" in stdout
    report = json.loads((tmp_path / "gpu_check.json").read_text())
    assert report["interrupted"] == "inference" and report["finished"]
    assert [r["part"] for r in report["rows"]] == ["lora", "inference", "inference"]


@pytest.mark.slow
def test_the_trainer_and_server_parts_run_on_the_cpu(tmp_path) -> None:
    """The real trainer (save, --resume, export) and the policy server on its export; QLoRA is CUDA only."""
    out = subprocess.run(check_cmd(tmp_path, "--parts", "trainer,qlora,serve", "--trainer-steps", "4"),
                         capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    rows = table_rows(out.stdout)
    assert [part_of(r) for r in rows] == ["trainer", "qlora", "serve"], out.stdout
    assert "2 steps + save, --resume to 4, export" in rows[0] and "exported hf/" in rows[0]
    assert "not run: QLoRA training is CUDA only" in rows[1]
    assert "req/s 8 concurrent" in rows[2] and "recompilations after warm-up: 0" in rows[2]
    assert "CUDA graphs recorded after warm-up: 0" in rows[2]


def test_the_log_counters_find_recompilations_and_graph_recordings() -> None:
    from prismatic.bench.gpu_check_runs import graph_recordings, recompilations

    log = ("V1224 torch/_dynamo/guards.py:3 [0/1] [__recompiles] Recompiling function _decode_step in decoding.py:89\n"
           "D1224 torch/_inductor/cudagraph_trees.py:2651 [__cudagraphs] [0/0] Recording function=0, mode=INFERENCE,"
           " cuda_graph_id=1, inputs: 4\nsomething else\n")
    assert len(recompilations(log)) == 1 and len(graph_recordings(log)) == 1


@pytest.mark.skipif(shutil.which("nvidia-smi") is not None, reason="this machine has nvidia-smi")
def test_the_script_stops_with_a_clear_message_without_a_gpu() -> None:
    out = subprocess.run(["bash", str(ROOT / "scripts/gpu_check.sh")], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "no GPU here" in out.stderr and out.stdout == ""


def report_for(parts: tuple[str, ...], tmp_path: Path):
    import io

    from prismatic.bench import gpu_check

    s = gpu_check.Settings(device="cpu", parts=parts, out=tmp_path)
    return gpu_check.Report(s, tmp_path / "gpu_check.json", stream=io.StringIO()), s


def test_an_error_in_one_part_is_its_row_and_the_next_part_runs(monkeypatch, tmp_path) -> None:
    from prismatic.bench import gpu_check

    def boom(s, device):
        yield gpu_check.Row("lora", "a first row")
        raise RuntimeError("CUDA out of memory | first line\nsecond line")

    def cannot(s, device):
        raise gpu_check.NotRun("CUDA only")
        yield

    monkeypatch.setattr(gpu_check, "init_group", lambda device: None)  # no process group left in this process
    monkeypatch.setattr(gpu_check, "runners", lambda: {"lora": boom, "qlora": cannot,
                                                       "fsdp": lambda s, device: [gpu_check.Row("fsdp", "ran")]})
    report, s = report_for(("lora", "qlora", "fsdp"), tmp_path)
    gpu_check.run(s, report, log=lambda *a, **k: None)
    assert [(r.part, r.what, r.note) for r in report.rows] == [
        ("lora", "a first row", ""), ("lora", "-", "ERROR RuntimeError: CUDA out of memory / first line"),
        ("qlora", "-", "not run: CUDA only"), ("fsdp", "ran", "")]
    assert report.not_run == {"qlora": "CUDA only"}
    written = json.loads((tmp_path / "gpu_check.json").read_text())
    assert len(written["rows"]) == 4 and not written["finished"]


def test_parts_after_the_budget_are_listed_as_not_run(monkeypatch, tmp_path) -> None:
    from prismatic.bench import gpu_check

    def slow(s, device):
        time.sleep(0.05)
        return [gpu_check.Row("lora", "ran")]

    monkeypatch.setattr(gpu_check, "init_group", lambda device: None)
    monkeypatch.setattr(gpu_check, "runners", lambda: {"lora": slow, "inference": slow, "serve": slow})
    report, s = report_for(("lora", "inference", "serve"), tmp_path)
    s.budget_s = 0.01
    gpu_check.run(s, report, log=lambda *a, **k: None)
    assert [r.part for r in report.rows] == ["lora", "inference", "serve"]
    assert set(report.not_run) == {"inference", "serve"} and "time budget" in report.not_run["serve"]


@pytest.mark.parametrize("error", [torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 2.00 GiB"),
                                   RuntimeError("NCCL error: unhandled cuda error, CUDA error: out of memory"),
                                   RuntimeError("CUBLAS_STATUS_ALLOC_FAILED when calling cublasCreate(handle)")])
def test_fsdp_retries_with_fewer_layers_after_out_of_memory(monkeypatch, error) -> None:
    from prismatic.bench import gpu_check_model

    calls = []

    def steps(s, device, layers):
        calls.append(layers)
        if len(calls) == 1:
            raise error
        return 0.5

    monkeypatch.setattr(gpu_check_model, "_fsdp_steps", steps)
    s = gpu_check_model.Settings(model_id="tiny-dinosiglip+tiny-llama", device="cpu", fsdp_layers=3)
    (row,) = gpu_check_model.part_fsdp(s, torch.device("cpu"))
    assert calls == [3, 2]
    assert "LLM cut to 2 of 3 layers: retried after out of memory" in row.what
    assert row.note.startswith("out of memory at 3 layers") and row.speed.startswith("2.00 steps/s")


def test_other_errors_are_not_retried(monkeypatch) -> None:
    from prismatic.bench import gpu_check_model

    def steps(s, device, layers):
        raise RuntimeError("shape mismatch")

    monkeypatch.setattr(gpu_check_model, "_fsdp_steps", steps)
    s = gpu_check_model.Settings(model_id="tiny-dinosiglip+tiny-llama", device="cpu", fsdp_layers=3)
    with pytest.raises(RuntimeError, match="shape mismatch"):
        list(gpu_check_model.part_fsdp(s, torch.device("cpu")))


def test_the_fsdp_part_keeps_every_layer_that_fits() -> None:
    from prismatic.bench.gpu_check_model import fsdp_layers_that_fit

    assert fsdp_layers_that_fit("tiny-dinosiglip+tiny-llama", 1e12, 8, 40)[:2] == (3, 3)
    assert fsdp_layers_that_fit("tiny-dinosiglip+tiny-llama", 0.0, 8, 40)[:2] == (1, 3)


@pytest.mark.slow
def test_the_lora_step_flops_of_the_7b_are_about_four_per_weight_and_token() -> None:
    """Forward + input-gradient backward of a frozen base: about 4 FLOPs per weight and token (7.5 B weights,
    256 patches + 40 text tokens, batch 8), a little more for the attention."""
    from prismatic.bench import memory
    from prismatic.bench.gpu_check_model import lora_step_flops

    a = memory.analyze(memory.MODEL_7B, "lora", 32)
    flops = lora_step_flops(a, 8, a.num_patches + 40)
    rough = 4 * 7.0e9 * (a.num_patches + 40) * 8
    assert 0.95 * rough < flops < 1.25 * rough, flops / rough
