"""A tiny VLA in the released layout evaluated on a real LIBERO suite (libero_spatial, 2 tasks x 2 trials, the step
limit shortened to keep it to minutes) by ``scripts/eval_libero.py``: in-process from its checkpoint directory, and
through ``vla_scripts/deploy.py`` with ``--policy-url``. Both write the per-episode file and the summary."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import requests
from repo_scripts import free_port
from tiny_models import make_tiny_vla, tiny_norm_stats

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[3]
MAX_STEPS = "8"


@pytest.fixture(scope="module")
def libero_checkpoint(tmp_path_factory) -> Path:
    """A tiny OpenVLA whose statistics are keyed as the release's LIBERO fine-tunes (``<suite>_no_noops``)."""
    from prismatic.models.checkpoint import save_checkpoint

    model, processor = make_tiny_vla(tiny_norm_stats(key="libero_spatial_no_noops"))
    return save_checkpoint(model, processor, tmp_path_factory.mktemp("ckpt") / "tiny-libero")


def run_cli(out: Path, *source: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(ROOT / "scripts" / "eval_libero.py"), *source, "--suite", "libero_spatial",
           "--tasks", "0,1", "--trials", "2", "--max-steps", MAX_STEPS, "--out", str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PRISMATIC_PROGRESS_INTERVAL": "0"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=ROOT, env=env)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return proc


def check_outputs(out: Path, proc: subprocess.CompletedProcess) -> list[dict]:
    rows = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert sorted((r["task"], r["init_state"]) for r in rows) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert all(r["steps"] == int(MAX_STEPS) or r["success"] for r in rows)
    assert all(r["queries"] == r["steps"] and r["seconds"] > 0 for r in rows)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["total"]["episodes"] == 4 and summary["protocol"]["unnorm_key"] == "libero_spatial_no_noops"
    assert "libero_spatial (all tasks)" in proc.stdout and "95 % Wilson" in proc.stdout
    assert "libero libero_spatial: 4/4" in proc.stderr  # the progress lines
    return rows


def test_in_process(libero_checkpoint, tmp_path) -> None:
    proc = run_cli(tmp_path / "eval", "--checkpoint", str(libero_checkpoint), "--threads", "1", "--video")
    rows = check_outputs(tmp_path / "eval", proc)
    assert all((tmp_path / "eval" / r["video"]).stat().st_size > 0 for r in rows)
    again = run_cli(tmp_path / "eval", "--checkpoint", str(libero_checkpoint), "--threads", "1", "--video")
    assert len((tmp_path / "eval" / "episodes.jsonl").read_text().splitlines()) == 4  # resumed: nothing to run
    assert "libero libero_spatial: 4/4" in again.stderr


def test_through_the_server(libero_checkpoint, tmp_path) -> None:
    port = free_port()
    log = tmp_path / "deploy.log"
    with open(log, "wb") as fh:
        server = subprocess.Popen([sys.executable, str(ROOT / "vla_scripts" / "deploy.py"), "--openvla_path",
                                   str(libero_checkpoint), "--port", str(port), "--threads", "1",
                                   "--log_level", "warning"], stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT)
    url = f"http://127.0.0.1:{port}"
    try:
        for _ in range(480):
            assert server.poll() is None, log.read_text()
            try:
                if requests.get(f"{url}/health", timeout=2).status_code == 200:
                    break
            except requests.exceptions.ConnectionError:
                pass
            subprocess.run(["sleep", "0.25"])
        check_outputs(tmp_path / "eval", run_cli(tmp_path / "eval", "--policy-url", url))
    finally:
        server.terminate()
        server.wait(timeout=30)
