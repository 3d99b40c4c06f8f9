"""The server's warm-up runs every compiled batch bucket on the worker thread that serves requests: compiled graphs
(CUDA-graph trees on a GPU) are recorded per thread, so a bucket warmed on another thread would be recorded again by
the first real request of that size."""

from __future__ import annotations

import threading

import numpy as np

from prismatic.serving.policy import Policy


def recording(policy: Policy) -> list[tuple[int, str]]:
    """Replace ``policy.predict`` by a recorder of (batch size, thread name): the threads are what is tested here,
    not the compilation (minutes on a CPU)."""
    calls: list[tuple[int, str]] = []

    def predict(images, instructions, *args, **kwargs):
        calls.append((len(images), threading.current_thread().name))
        return np.zeros((len(images), 7))

    policy.predict = predict
    return calls


def test_every_compiled_bucket_is_warmed_on_the_worker_thread(tiny_vla) -> None:
    model, processor = tiny_vla
    policy = Policy(model, processor, compile=True, max_batch_size=8)
    calls = recording(policy)
    try:
        policy.warmup(timeout=60)
        assert [size for size, _ in calls] == [1, 2, 4, 8]
        assert {name for _, name in calls} == {"policy-worker"}
        # the worker still serves requests afterwards
        assert policy.act(np.zeros((32, 32, 3), np.uint8), "go", timeout=60).shape == (7,)
    finally:
        policy.close()


def test_a_caller_thread_warm_up_stays_in_the_caller(tiny_vla) -> None:
    model, processor = tiny_vla
    policy = Policy(model, processor)
    calls = recording(policy)
    policy.warmup(in_worker=False)
    assert calls == [(1, threading.current_thread().name)] and policy._worker is None
