"""The FAST round-trip table on an RLDS dataset the test writes: held-out episodes, error falling and ids per chunk
rising with the scale, within the rounding's bound, beside the 256 bins."""

from __future__ import annotations

import numpy as np

from prismatic.bench.fast_round_trip import chunks_of, episode_actions, markdown, round_trip_table
from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets


def test_chunks_repeat_the_last_action_past_the_end() -> None:
    episode = np.arange(6, dtype=float).reshape(3, 2)
    chunks = chunks_of(episode, 3)
    assert len(chunks) == 3
    np.testing.assert_array_equal(chunks[2], [[4, 5], [4, 5], [4, 5]])


def test_the_table_on_held_out_episodes(tmp_path) -> None:
    write_tiny_datasets(tmp_path, episodes=10, steps=12, size=16, seed=0)
    episodes = episode_actions(tmp_path, "bridge_orig")
    assert len(episodes) == 10 and episodes[0].shape == (12, 7)
    rows, bins = round_trip_table(episodes, 4, [2.0, 10.0, 50.0], vocab_size=256)
    assert bins["test_chunks"] == 2 * 12 and bins["fit_chunks"] == 8 * 12  # every fifth episode held out
    errors = [r.mean_abs_error for r in rows]
    assert errors == sorted(errors, reverse=True) and errors[-1] < 0.01
    assert rows[0].ids_per_chunk <= rows[-1].ids_per_chunk
    for r in rows:
        assert r.mean_abs_error <= 0.5 / r.scale * np.sqrt(4)  # an element's share of the rounded coefficients
    assert abs(bins["mean_abs_error"] - 1 / 255 / 2) < 1 / 255 / 2  # half a bin at most
    table = markdown(rows, bins, 4, 7)
    assert table.count("| FAST |") == 3 and "| 256 bins |" in table
    rows, _ = round_trip_table(episodes, 4, [10.0, 5000.0], vocab_size=256)  # too fine for 256 ids: said, not raised
    assert not rows[0].skipped and "more than vocab_size=256" in rows[1].skipped
