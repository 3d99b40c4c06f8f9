"""The quick-start variants the experiment runner knows by name (``--variant NAME``): each one written out as a
:class:`~prismatic.eval.metaworld.variants.QuickstartVariant`, its name the one that class writes.

A name is looked up here, never parsed: a configuration that is not below is added as one more line (its name
follows from its fields), so what a name runs is always visible in this file. The names are those of the validation
grid and of every experiment in ``docs/results.md``; ``metaworld-`` may be left off when typing one.
"""

from __future__ import annotations

from typing import Iterable, Mapping

from prismatic.eval.metaworld.variants import PREFIX, QUICKSTART_DEFAULT
from prismatic.eval.metaworld.variants import QuickstartVariant as V

#: The validation grid (docs/results.md): heads {tokens K=1, l1 K=8 executing 4} x inputs {third-person, +wrist,
#: +wrist +proprio}, tokens head first.
VALIDATION_GRID: tuple[V, ...] = tuple(
    V(head, chunk, execute, wrist=wrist, proprio=proprio)
    for head, chunk, execute in (("tokens", 1, None), ("l1", 8, 4))
    for wrist, proprio in ((False, False), (True, False), (True, True)))

#: The later experiments of docs/results.md, one configuration each.
EXPERIMENTS: tuple[V, ...] = (
    V(image_aug=True),                                        # metaworld-aug
    V(lr_schedule="constant"),                                # metaworld-constant-lr
    V("l1", 8, 2, wrist=True),                                # metaworld-l1-k8-x2-wrist
    V("l1", 8, 4, wrist=True, ema=True),                      # metaworld-l1-k8-x4-wrist-ema
    V("l1", 8, 4, wrist=True, batch_size=16),                 # metaworld-l1-k8-x4-wrist-b16
    *(V("l1", 8, 4, wrist=True, batch_size=16, train_seed=s) for s in (8, 9, 10)),  # ...-b16-ts8/9/10
    QUICKSTART_DEFAULT,                                       # metaworld-tokens-parallel-k8-x4-wrist
    *(V("tokens-parallel", 8, 4, wrist=True, train_seed=s) for s in (8, 9, 10)),   # ...-ts8/9/10
)


def _by_name(variants: Iterable[V]) -> dict[str, V]:
    table: dict[str, V] = {}
    for variant in variants:
        if table.setdefault(variant.name, variant) != variant:
            raise ValueError(f"two different variants are both named {variant.name!r}")
    return table


#: Every named variant, by name.
NAMED_VARIANTS: Mapping[str, V] = _by_name((*VALIDATION_GRID, *EXPERIMENTS))


def lookup(name: str) -> V:
    """The variant named ``name`` (``metaworld-l1-k8-x4-wrist`` or ``l1-k8-x4-wrist``); a ``KeyError`` that lists
    the known names otherwise."""
    full = name if name == PREFIX or name.startswith(PREFIX + "-") else f"{PREFIX}-{name}"
    try:
        return NAMED_VARIANTS[full]
    except KeyError:
        raise KeyError(f"no variant is named {name!r}; the named ones are {sorted(NAMED_VARIANTS)} (add a new one "
                       f"to scripts/metaworld_experiments/named_variants.py)") from None
