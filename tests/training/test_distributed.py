"""Process-group helpers under ``torchrun --nproc_per_node 2`` (gloo): rank 0's long start-up work outlasts the
default group's timeout without killing the job, because the ranks wait on a group of their own."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from repo_scripts import free_port

WORKER = '''
import sys, time
from datetime import timedelta
import torch.distributed as dist
from prismatic.training import distributed
ctx = distributed.init_distributed(timeout_s=60.0)  # time for both ranks to start on a loaded machine
dist.barrier()
dist.distributed_c10d._set_pg_timeout(timedelta(seconds=2))  # from now on the default group gives up after 2 s
order = []
with distributed.main_first("a slow statistics pass", timeout_s=float(sys.argv[2])):
    if ctx.is_main:
        time.sleep(5.0)
    order.append(time.time())
open(f"{sys.argv[1]}.{ctx.rank}", "w").write(repr(order[0]))
distributed.barrier()  # the default group still works afterwards
distributed.shutdown()
'''


def launch(tmp_path, timeout_s: float) -> subprocess.CompletedProcess:
    worker = tmp_path / "worker.py"
    worker.write_text(WORKER)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_port", str(free_port()),
           str(worker), str(tmp_path / "done"), str(timeout_s)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1"})


def test_the_other_ranks_wait_past_the_default_timeout_for_rank_0(tmp_path) -> None:
    proc = launch(tmp_path, 60.0)
    assert proc.returncode == 0, proc.stderr[-3000:]
    main, other = (float((tmp_path / f"done.{r}").read_text()) for r in (0, 1))
    assert other >= main  # rank 1 entered the block after rank 0 left it


@pytest.mark.slow
def test_a_timeout_names_what_the_ranks_waited_for(tmp_path) -> None:
    proc = launch(tmp_path, 1.0)
    assert proc.returncode != 0
    assert "no rank 0 after 1 s (a slow statistics pass)" in proc.stderr, proc.stderr[-3000:]
