"""The rank-independent data position and the re-dealt stream of a resume on another number of ranks: the
deterministic mixture rule and its bound, its TF twin, and RLDSDataset's re-deal (deterministic, weights kept, itself
exactly resumable)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from prismatic.vla.datasets.stream_position import DataPosition, Redeal, balanced_choices, plan_redeal

FAST = dict(traj_read_threads=1, traj_transform_threads=1, frame_transform_threads=1)


def test_balanced_choices_pay_the_credit_first_then_stay_within_a_sample_of_each_share() -> None:
    rng = np.random.default_rng(0)
    for _ in range(60):
        k = int(rng.integers(2, 12))
        p = rng.dirichlet(np.ones(k))
        credits = rng.normal(size=k) * 4
        credits -= credits.mean()
        draws = int(np.max(-credits / p)) + 500  # a dataset ahead of its share waits |credit| / weight draws
        drawn, paid = np.zeros(k), False
        for n, d in enumerate(itertools.islice(balanced_choices(p, credits), draws), start=1):
            drawn[d] += 1
            owed = p * n + credits - drawn  # > 0: behind its share
            assert owed.min() > min(credits.min(), 0) - 1  # nobody ever ahead by more than its credit + 1
            paid = paid or bool(np.all(owed > -1))
            if paid:  # over-sampled by less than one sample; under-sampled by less than datasets - 1
                assert owed.min() > -1 and owed.max() < k - 1
        assert paid


def test_plan_redeal_splits_the_job_position_over_the_new_ranks() -> None:
    position = DataPosition({"a": 61, "b": 35}, generation=0)
    plans = [plan_redeal(position, {"a": 0.5, "b": 0.5}, r, 2) for r in range(2)]
    assert [p.skips for p in plans] == [[31, 18], [30, 17]]
    assert plans[0].credits == plans[1].credits == [-6.5, 6.5]  # a is 13 ahead of its 48, b 13 behind
    assert {p.generation for p in plans} == {1} and {p.seed_key for p in plans} == {96}
    assert Redeal.from_json(plans[0].to_json()) == plans[0]
    with pytest.raises(ValueError, match="lacks"):
        plan_redeal(DataPosition({"c": 1}), {"a": 1.0}, 0, 1)


def test_the_tf_rule_draws_what_the_numpy_rule_draws() -> None:
    from prismatic.vla.datasets.pipeline.dataset import balanced_choice_dataset

    p, credits = [0.2, 0.5, 0.3], [1.5, -2.0, 0.5]
    tf_draws = list(balanced_choice_dataset(p, credits).take(500).as_numpy_iterator())
    assert tf_draws == list(itertools.islice(balanced_choices(p, credits), 500))


def test_a_redealt_stream_is_deterministic_keeps_the_weights_and_resumes_exactly(mix_data_dir: Path) -> None:
    from prismatic.vla.datasets.datasets import RLDSDataset

    kwargs = dict(data_root_dir=mix_data_dir, data_mix=[("tiny_mix_a", 1.0), ("tiny_mix_b", 3.0)],
                  batch_transform=None, resize_resolution=(16, 16), shuffle_buffer_size=32, seed=5, **FAST)
    # two ranks consumed 20 samples each; the job's position is their sum
    ranks = [RLDSDataset(**kwargs, rank=r, world_size=2) for r in range(2)]
    for ds in ranks:
        list(itertools.islice(iter(ds), 20))
    position = DataPosition({n: sum(ds.consumed()[n] for ds in ranks) for n in ranks[0].sample_weights})
    assert position.samples == 40

    def redealt() -> RLDSDataset:
        ds = RLDSDataset(**kwargs, rank=0, world_size=1)
        ds.redeal(position)
        return ds

    one = redealt()
    head = list(itertools.islice(iter(one), 30))
    state = one.state_dict()
    tail = list(itertools.islice(iter(one), 30))
    again = list(itertools.islice(iter(redealt()), 60))
    for a, b in zip(head + tail, again):
        np.testing.assert_array_equal(a["observation"]["image_primary"], b["observation"]["image_primary"])
    # the job's counts after the re-deal: within one sample (one rank) of each dataset's share of all 100
    weights = one.sample_weights
    job = {n: position.consumed[n] + one.consumed()[n] for n in weights}
    for n, w in weights.items():
        assert abs(job[n] - w * 100) < 1, (job, weights)
    # the re-dealt stream resumes exactly at its own world size, and its origin is the job's position
    resumed = RLDSDataset(**kwargs, rank=0, world_size=1)
    resumed.load_state_dict(state)
    assert resumed.origin() == DataPosition(position.consumed, 1)
    for a, b in zip(itertools.islice(iter(resumed), 30), tail):
        assert a["dataset_name"] == b["dataset_name"]
        np.testing.assert_array_equal(a["observation"]["image_primary"], b["observation"]["image_primary"])
