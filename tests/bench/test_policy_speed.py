"""The checkpoint timing the experiment runner uses: Policy.predict at a few batch sizes, on one thread, in this
process or a fresh one."""

from __future__ import annotations

import pytest
import torch

from prismatic.bench.policy_speed import measure_in_subprocess, measure_policy_speed


def test_actions_per_second_of_a_checkpoint(tiny_vla_dir) -> None:
    threads = torch.get_num_threads()
    speed = measure_policy_speed(tiny_vla_dir, batch_sizes=(1, 2), iters=1, warmup=0, executed_per_query=3)
    assert torch.get_num_threads() == threads  # restored
    assert speed["threads"] == 1 and speed["executed_per_query"] == 3 and set(speed["batch"]) == {"1", "2"}
    for b, row in speed["batch"].items():
        assert row["seconds"] > 0
        assert row["actions_per_s"] == pytest.approx(row["queries_per_s"] * 3)
        assert row["actions_per_s"] == pytest.approx(int(b) * 3 / row["seconds"])


def test_in_a_fresh_process(tiny_vla_dir) -> None:
    speed = measure_in_subprocess(tiny_vla_dir, batch_sizes=[1], iters=1, warmup=0)
    assert speed["action_chunk"] == speed["executed_per_query"] == 1 and speed["batch"]["1"]["actions_per_s"] > 0
