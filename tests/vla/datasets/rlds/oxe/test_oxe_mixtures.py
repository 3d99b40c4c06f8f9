"""Named OXE / LIBERO mixtures and ``sampling_weights``."""

from __future__ import annotations

import pytest

from prismatic.vla.datasets.oxe import OXE_DATASET_CONFIGS, OXE_NAMED_MIXTURES, get_mixture, sampling_weights

REQUIRED = [
    "bridge",
    "oxe_magic_soup",
    "oxe_magic_soup_plus",
    "oxe_magic_soup_plus_minus",
    "libero_spatial_no_noops",
    "libero_object_no_noops",
    "libero_goal_no_noops",
    "libero_10_no_noops",
    "libero_4_task_suites_no_noops",
]
#: the datasets of the paper's appendix-A table
PAPER_TABLE = {
    "fractal20220817_data", "kuka", "bridge_orig", "taco_play", "jaco_play", "berkeley_cable_routing", "roboturk",
    "viola", "berkeley_autolab_ur5", "toto", "language_table", "stanford_hydra_dataset_converted_externally_to_rlds",
    "austin_buds_dataset_converted_externally_to_rlds", "nyu_franka_play_dataset_converted_externally_to_rlds",
    "furniture_bench_dataset_converted_externally_to_rlds", "ucsd_kitchen_dataset_converted_externally_to_rlds",
    "austin_sailor_dataset_converted_externally_to_rlds", "austin_sirius_dataset_converted_externally_to_rlds",
    "dlr_edan_shared_control_converted_externally_to_rlds", "iamlab_cmu_pickup_insert_converted_externally_to_rlds",
    "utaustin_mutex", "berkeley_fanuc_manipulation", "cmu_stretch", "bc_z", "fmb_dataset", "dobbe", "droid",
}  # fmt: skip


@pytest.mark.parametrize("name", REQUIRED)
def test_mixture_is_registered_with_registered_datasets(name: str) -> None:
    mixture = OXE_NAMED_MIXTURES[name]
    assert mixture and all(weight > 0 for _, weight in mixture)
    assert {dataset for dataset, _ in mixture} <= set(OXE_DATASET_CONFIGS)
    assert len({dataset for dataset, _ in mixture}) == len(mixture)


def test_plus_mixture_is_the_paper_table() -> None:
    assert {name for name, _ in OXE_NAMED_MIXTURES["oxe_magic_soup_plus"]} == PAPER_TABLE


def test_plus_minus_drops_droid_and_language_table_and_upweights_fractal() -> None:
    plus = dict(OXE_NAMED_MIXTURES["oxe_magic_soup_plus"])
    minus = dict(OXE_NAMED_MIXTURES["oxe_magic_soup_plus_minus"])
    assert set(plus) - set(minus) == {"droid", "language_table"}
    assert minus.pop("fractal20220817_data") == 1.0
    assert all(plus[name] == weight for name, weight in minus.items())


def test_magic_soup_plus_sampling_matches_the_paper_table_ratios() -> None:
    """With the reference statistics' transition counts the weights give appendix A's percentages."""
    counts = {"fractal20220817_data": 3_786_400, "bridge_orig": 2_135_463, "droid": 27_044_326}
    subset = [(name, w) for name, w in OXE_NAMED_MIXTURES["oxe_magic_soup_plus"] if name in counts]
    shares = sampling_weights(subset, counts)
    table = {"fractal20220817_data": 12.7, "bridge_orig": 13.3, "droid": 10.0}  # percent, appendix A
    for name in ("fractal20220817_data", "droid"):
        measured = shares[name] / shares["bridge_orig"]
        assert measured == pytest.approx(table[name] / table["bridge_orig"], rel=0.02)


def test_libero_mixtures() -> None:
    suites = ["libero_spatial_no_noops", "libero_object_no_noops", "libero_goal_no_noops", "libero_10_no_noops"]
    assert OXE_NAMED_MIXTURES["libero_4_task_suites_no_noops"] == [(suite, 1.0) for suite in suites]
    for suite in suites:
        assert OXE_NAMED_MIXTURES[suite] == [(suite, 1.0)]
    assert get_mixture("bridge") == [("bridge_orig", 1.0)]


def test_sampling_weights_is_weight_times_transitions_normalized() -> None:
    shares = sampling_weights([("a", 3.0), ("b", 1.0), ("c", 0.5)], {"a": 100, "b": 100, "c": 400})
    assert shares == pytest.approx({"a": 0.5, "b": 1 / 6, "c": 1 / 3})
    assert sum(shares.values()) == pytest.approx(1.0)


def test_sampling_weights_accepts_a_registered_name() -> None:
    counts = {
        "libero_spatial_no_noops": 1,
        "libero_object_no_noops": 1,
        "libero_goal_no_noops": 2,
        "libero_10_no_noops": 4,
    }
    shares = sampling_weights("libero_4_task_suites_no_noops", counts)
    assert shares["libero_10_no_noops"] == pytest.approx(0.5)


def test_sampling_weights_errors() -> None:
    with pytest.raises(KeyError, match="no transition count"):
        sampling_weights([("a", 1.0), ("b", 1.0)], {"a": 10})
    with pytest.raises(ValueError, match="more than once"):
        sampling_weights([("a", 1.0), ("a", 2.0)], {"a": 10})
    with pytest.raises(ValueError, match="no transitions"):
        sampling_weights([("a", 1.0)], {"a": 0})
    with pytest.raises(ValueError, match="unknown data mixture"):
        sampling_weights("no_such_mixture", {})
