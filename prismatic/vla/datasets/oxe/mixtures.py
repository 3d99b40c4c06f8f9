"""Named data mixtures (lists of ``(dataset, weight)``) and the sampling weights they imply.

A dataset's share of the samples is its mixture weight times its number of transitions, normalized over the
mixture (:func:`sampling_weights`). The weights are those of the OpenVLA reference mixtures, which take Octo's
"magic soup" weights for the datasets that pass OpenVLA's filter (single arm, end-effector control, a
third-person camera):

* ``oxe_magic_soup`` - Octo's mixture restricted to those datasets, with BridgeData from the project website.
* ``oxe_magic_soup_plus`` - adds BC-Z, FMB, DobbE and DROID (weight 0.06, about 10 % of the samples). With the
  datasets' transition counts this gives the percentages of the paper's appendix-A table (e.g. Fractal and Kuka
  12.7 % each, Bridge 13.3 %, DROID 10.0 %); it is the mixture of the first two thirds of pre-training.
* ``oxe_magic_soup_plus_minus`` - the mixture the released ``openvla-7b`` names: the same list without DROID
  (removed for the last third of training, paper section 3 and appendix A) and without Language Table, with
  Fractal's weight raised to 1.0.
"""

from __future__ import annotations

from prismatic.vla.datasets.oxe.registry import get_mixture, register_mixture

_MAGIC_SOUP: list[tuple[str, float]] = [
    ("fractal20220817_data", 0.54087122203),  # weight chosen so that Fractal and Kuka are sampled equally
    ("kuka", 0.8341046294),
    ("bridge_orig", 1.0),
    ("taco_play", 2.0),
    ("jaco_play", 1.0),
    ("berkeley_cable_routing", 1.0),
    ("roboturk", 2.0),
    ("viola", 2.0),
    ("berkeley_autolab_ur5", 2.0),
    ("toto", 1.0),
    ("language_table", 0.1),
    ("stanford_hydra_dataset_converted_externally_to_rlds", 2.0),
    ("austin_buds_dataset_converted_externally_to_rlds", 1.0),
    ("nyu_franka_play_dataset_converted_externally_to_rlds", 3.0),
    ("furniture_bench_dataset_converted_externally_to_rlds", 0.1),
    ("ucsd_kitchen_dataset_converted_externally_to_rlds", 2.0),
    ("austin_sailor_dataset_converted_externally_to_rlds", 1.0),
    ("austin_sirius_dataset_converted_externally_to_rlds", 1.0),
    ("dlr_edan_shared_control_converted_externally_to_rlds", 1.0),
    ("iamlab_cmu_pickup_insert_converted_externally_to_rlds", 1.0),
    ("utaustin_mutex", 1.0),
    ("berkeley_fanuc_manipulation", 2.0),
    ("cmu_stretch", 1.0),
]
_PLUS_DATASETS: list[tuple[str, float]] = [("bc_z", 0.2), ("fmb_dataset", 1.0), ("dobbe", 0.2)]
_MINUS = {"language_table", "droid"}
_LIBERO_SUITES = ["libero_spatial_no_noops", "libero_object_no_noops", "libero_goal_no_noops", "libero_10_no_noops"]

OXE_MIXTURES: dict[str, list[tuple[str, float]]] = {
    "bridge": [("bridge_orig", 1.0)],
    # Two datasets of different layouts (the tiny CPU mixture of the multi-rank tests and the README's torchrun example)
    "bridge_fractal": [("bridge_orig", 1.0), ("fractal20220817_data", 1.0)],
    "oxe_magic_soup": _MAGIC_SOUP,
    "oxe_magic_soup_plus": _MAGIC_SOUP + _PLUS_DATASETS + [("droid", 0.06)],
    "oxe_magic_soup_plus_minus": [
        (name, 1.0 if name == "fractal20220817_data" else weight)
        for name, weight in _MAGIC_SOUP + _PLUS_DATASETS
        if name not in _MINUS
    ],
    **{suite: [(suite, 1.0)] for suite in _LIBERO_SUITES},
    "libero_4_task_suites_no_noops": [(suite, 1.0) for suite in _LIBERO_SUITES],
}


def sampling_weights(mixture: str | list[tuple[str, float]], num_transitions: dict[str, int]) -> dict[str, float]:
    """Per-dataset sampling probabilities of a mixture: ``weight * num_transitions``, normalized to sum to 1.

    ``mixture`` is a registered mixture / dataset name or a ``(dataset, weight)`` list; ``num_transitions`` maps
    each of its datasets to its transition count (from the dataset statistics).
    """
    pairs = get_mixture(mixture) if isinstance(mixture, str) else list(mixture)
    names = [name for name, _ in pairs]
    duplicates = sorted({name for name in names if names.count(name) > 1})
    if duplicates:
        raise ValueError(f"mixture lists datasets more than once: {duplicates}")
    missing = [name for name in names if name not in num_transitions]
    if missing:
        raise KeyError(f"no transition count for datasets {missing}; counts are known for {sorted(num_transitions)}")
    raw = {name: float(weight) * float(num_transitions[name]) for name, weight in pairs}
    total = sum(raw.values())
    if total <= 0:
        raise ValueError(f"mixture {names} has no transitions to sample (weights x counts sum to {total})")
    return {name: value / total for name, value in raw.items()}


def register_oxe_mixtures() -> None:
    """Register every mixture of :data:`OXE_MIXTURES`."""
    for name, datasets in OXE_MIXTURES.items():
        register_mixture(name, datasets)


register_oxe_mixtures()
