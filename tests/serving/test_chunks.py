"""Action chunks through the serving stack: the policy and the app answer ``[K, D]``, ``/metadata`` says the chunk,
``OpenLoopChunks`` executes ``execute_steps`` of each chunk before querying again, and the Meta-World harness does
the same with a chunked policy."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from prismatic.conf.models import ModelConfig
from prismatic.models.materialize import build_processor, build_tokenizer, build_vla, vla_config
from prismatic.serving.client import ChunkBuffer, OpenLoopChunks
from prismatic.serving.policy import Policy
from tiny_models import TINY_MODEL, random_image, tiny_norm_stats

CHUNK = 3


def _policy(head: str) -> Policy:
    model_cfg = ModelConfig.named(TINY_MODEL)
    tokenizer = build_tokenizer(model_cfg)
    config = vla_config(model_cfg, tiny_norm_stats(7), tokenizer, action_head=head, action_chunk=CHUNK, action_dim=7)
    if head == "fast":  # a tokenizer fitted on random chunks: the served path, not the quality, is under test
        from prismatic.vla.fast_tokenizer import FastTokenizer

        chunks = [np.random.default_rng(i).uniform(-1, 1, (CHUNK, 7)) for i in range(200)]
        config.fast_tokenizer = FastTokenizer.train(chunks, CHUNK, 7, vocab_size=256).to_dict()
    torch.manual_seed(0)
    return Policy(build_vla(config).eval(), build_processor(config, tokenizer))


@pytest.fixture(scope="module")
def chunked_policy():
    return _policy("l1")


@pytest.mark.parametrize("head", ["l1", "fast", "flow"])
def test_the_app_answers_a_chunk_and_metadata_names_it(head, rng) -> None:
    import json_numpy
    from fastapi.testclient import TestClient

    from prismatic.serving.app import create_app

    chunked_policy = _policy(head)
    client = TestClient(create_app(chunked_policy))
    meta = client.get("/metadata").json()
    assert meta["action_chunk"] == CHUNK and meta["action_head"] == head
    reply = client.post("/act", content=json_numpy.dumps({"image": random_image(rng, 64), "instruction": "pick it"}))
    assert reply.status_code == 200
    chunk = np.asarray(reply.json())
    assert chunk.shape == (CHUNK, 7) and np.isfinite(chunk).all()
    direct = chunked_policy.predict([random_image(np.random.default_rng(1), 64)] * 2, ["a", "b"])
    assert direct.shape == (2, CHUNK, 7)


def test_open_loop_chunks_execute_n_steps_then_requery() -> None:
    calls = []

    def query():
        calls.append(1)
        return np.arange(4 * 2, dtype=float).reshape(4, 2) + 100 * len(calls)

    stepper = OpenLoopChunks(query, execute_steps=2)
    got = [stepper.next_action() for _ in range(5)]
    assert len(calls) == 3
    np.testing.assert_array_equal(got[0], [100, 101])
    np.testing.assert_array_equal(got[2], [200, 201])
    single = OpenLoopChunks(lambda: np.zeros(7))
    assert single.next_action().shape == (7,)
    with pytest.raises(ValueError, match="exceeds the policy's chunk of 4"):
        OpenLoopChunks(query, execute_steps=5).next_action()


def test_ensembled_chunks_execute_the_mean_of_overlapping_predictions() -> None:
    # chunks of 4 executing 2: each step after the first two is predicted by this chunk and the one before
    answers = [np.arange(4.0)[:, None] + 10 * q for q in range(4)]  # query q predicts 10q + 0, 1, 2, 3
    stepper = OpenLoopChunks(iter(answers).__next__, execute_steps=2, ensemble=True)
    got = [float(stepper.next_action()[0]) for _ in range(6)]
    # steps 0-1: query 0 alone; steps 2-3: mean of query 0's 2, 3 and query 1's 10, 11; steps 4-5: 12/13 with 20/21
    assert got == [0.0, 1.0, 6.0, 7.0, 16.0, 17.0]
    plain = OpenLoopChunks(iter(answers).__next__, execute_steps=2)
    assert [float(plain.next_action()[0]) for _ in range(6)] == [0.0, 1.0, 10.0, 11.0, 20.0, 21.0]
    stepper.reset()  # a new episode forgets the old chunks
    assert float(stepper.next_action()[0]) == 30.0
    buffer = ChunkBuffer(execute_steps=3, ensemble=True)
    with pytest.raises(RuntimeError, match="push the policy's next answer"):
        buffer.pop()
    buffer.push(np.ones((3, 2)))
    assert not buffer.needs_query and [buffer.pop().tolist() for _ in range(3)] == [[1, 1]] * 3 and buffer.needs_query


class CountingChunkPolicy:
    """Answers ``[B, K, 4]`` chunks and counts queries."""

    def __init__(self, chunk: int, first: float = 0.0, rest: float = 0.0) -> None:
        self.chunk, self.queries, self.first, self.rest = chunk, 0, first, rest

    def act_batch(self, images, instructions):
        self.queries += len(images)
        actions = np.zeros((len(images), self.chunk, 4), dtype=np.float32)
        actions[:, : self.chunk // 2, 0], actions[:, self.chunk // 2:, 0] = self.first, self.rest  # x moves
        return actions


def test_the_harness_executes_chunks_open_loop() -> None:
    from prismatic.eval.metaworld.evaluate import evaluate

    steps = 12
    policy = CountingChunkPolicy(chunk=4)
    results = evaluate(policy, ["drawer-open-v3"], episodes_per_task=1, max_steps=steps, n_parallel_envs=1,
                       progress=False, execute_steps=3)
    assert results["tasks"]["drawer-open-v3"]["mean_episode_length"] == steps
    assert policy.queries == steps // 3
    # a policy that says how many to execute (its checkpoint's policy settings) needs no argument
    policy = CountingChunkPolicy(chunk=4)
    policy.execute_steps = 2
    evaluate(policy, ["drawer-open-v3"], episodes_per_task=1, max_steps=steps, n_parallel_envs=1, progress=False)
    assert policy.queries == steps // 2


def test_the_harness_ensembles_overlapping_chunks() -> None:
    from prismatic.eval.metaworld.evaluate import evaluate

    def run(ensemble: bool) -> tuple[float, int]:
        # each chunk moves +x in its first half and -x in its second: executed plainly the arm keeps moving, averaged
        # with the previous chunk's second half it stands still after the first half-chunk
        policy = CountingChunkPolicy(chunk=4, first=1.0, rest=-1.0)
        result = evaluate(policy, ["reach-v3"], episodes_per_task=1, max_steps=12, n_parallel_envs=1, progress=False,
                          execute_steps=2, ensemble=ensemble)
        return result["tasks"]["reach-v3"]["per_episode"][0]["return"], policy.queries

    (plain, plain_queries), (averaged, averaged_queries) = run(False), run(True)
    assert plain_queries == averaged_queries == 6  # the same query rate
    assert plain != averaged


def test_open_loop_chunks_from_a_server_execute_what_the_checkpoint_says(chunked_policy) -> None:
    """``OpenLoopChunks.from_server`` reads ``execute_steps`` off ``/metadata`` (the checkpoint's policy settings);
    an explicit value overrides it, and a server that does not say gets whole chunks."""
    from types import SimpleNamespace

    from prismatic.vla.policy_settings import PolicySettings

    model = chunked_policy.model
    model.policy_settings = PolicySettings.from_model_config(model.config).override(execute_steps=2)[0]
    try:
        served = Policy(model, chunked_policy.processor)  # what deploy.py builds from the checkpoint
        client = SimpleNamespace(metadata=served.metadata)  # PolicyClient.metadata(): the JSON of /metadata
        calls = []

        def query():
            calls.append(1)
            return np.zeros((CHUNK, 7)) + len(calls)

        stepper = OpenLoopChunks.from_server(client, query)
        assert [stepper.next_action()[0] for _ in range(4)] == [1, 1, 2, 2] and served.metadata()["execute_steps"] == 2
        assert OpenLoopChunks.from_server(client, query, execute_steps=1).buffer.execute_steps == 1
        released = SimpleNamespace(metadata=lambda: {"action_chunk": CHUNK})
        assert OpenLoopChunks.from_server(released, query).buffer.execute_steps is None
    finally:
        model.policy_settings = None
