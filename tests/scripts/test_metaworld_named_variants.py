"""The experiment runner's named variants (scripts/metaworld_experiments/named_variants.py): each is registered under
the name its fields write, the names the docs and the runner's help type all resolve, and an unknown name lists
the known ones."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from script_packages import load_script_module

from prismatic.eval.metaworld.variants import QUICKSTART_DEFAULT, QuickstartVariant

named = load_script_module("metaworld_experiments", "named_variants")
REPO = Path(__file__).resolve().parents[2]


def test_every_variant_is_registered_under_its_own_name() -> None:
    assert all(name == variant.name for name, variant in named.NAMED_VARIANTS.items())
    assert [v.name for v in named.VALIDATION_GRID] == [
        "metaworld", "metaworld-wrist", "metaworld-wrist-proprio", "metaworld-l1-k8-x4",
        "metaworld-l1-k8-x4-wrist", "metaworld-l1-k8-x4-wrist-proprio"]
    assert named.lookup("metaworld-tokens-parallel-k8-x4-wrist") == QUICKSTART_DEFAULT
    assert named.lookup("l1-k8-x4-wrist-b16-ts9") == QuickstartVariant("l1", 8, 4, wrist=True, batch_size=16,
                                                                       train_seed=9)
    assert named.lookup("metaworld") == QuickstartVariant()


def test_the_names_the_docs_type_resolve() -> None:
    """Every ``--variant NAME`` in docs/ and in the runner's usage is a named variant."""
    texts = [p.read_text() for p in [*REPO.glob("docs/*.md"), REPO / "README.md",
                                     REPO / "scripts/run_metaworld_experiments.py"]]
    typed = {m for text in texts for m in re.findall(r"--variant\s+(metaworld[\w.-]*)", text)}
    assert len(typed) > 10
    for name in typed:
        assert named.lookup(name).name == name


def test_an_unknown_name_lists_the_known_ones() -> None:
    with pytest.raises(KeyError, match="no variant is named 'metaworld-l2-k8'.*metaworld-wrist"):
        named.lookup("metaworld-l2-k8")
