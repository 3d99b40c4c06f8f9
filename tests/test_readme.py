"""The README's commands that run on a laptop work as printed: the two-rank CPU ``torchrun`` example."""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def readme_block(after: str) -> list[str]:
    text = (ROOT / "README.md").read_text()
    start = text.index(after)
    block = re.search(r"```bash\n(.*?)```", text[start:], re.S)
    assert block, f"no bash block after {after!r} in README.md"
    return [line for line in block.group(1).splitlines() if line.strip() and not line.startswith("#")]


@pytest.mark.slow  # two torchrun ranks for a minute; the distributed trainer tests cover the path by default
def test_the_two_rank_cpu_torchrun_example_runs_as_printed(tmp_path) -> None:
    lines = readme_block("The same `torchrun` path on a laptop")
    assert len(lines) == 2 and lines[1].startswith("torchrun --nproc_per_node 2")
    for line in lines:
        argv = shlex.split(line.replace("/tmp/tiny_rlds", str(tmp_path / "data")).replace("/tmp/runs", str(tmp_path / "runs")))
        program = {"python": [sys.executable], "torchrun": [shutil.which("torchrun") or sys.executable]}[argv[0]]
        if argv[0] == "torchrun" and program == [sys.executable]:
            program += ["-m", "torch.distributed.run"]
        proc = subprocess.Popen(program + argv[1:], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, start_new_session=True)
        try:
            _, err = proc.communicate(timeout=600)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            raise
        assert proc.returncode == 0, f"{line}\n{err[-4000:]}"
    run = tmp_path / "runs" / "tiny-mix"
    rows = [json.loads(r) for r in (run / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 20 and rows[-1]["samples"] == 16
    assert {"bridge_orig/samples", "fractal20220817_data/samples"} <= set().union(*rows)
    assert (run / "hf" / "config.json").is_file()
