"""The one lookup both config registries (models, VLA experiments) share: a registered config by name."""

from __future__ import annotations

from typing import Any, ClassVar


class NamedChoices:
    """Mixin for a draccus ``ChoiceRegistry`` config: ``Config.named(id)`` builds the config registered as ``id``.

    It holds no registry of its own (draccus gives each registry class one), so mixing it into several
    registries keeps their names apart.
    """

    #: what the registered configs are, for the error message ("model config", "VLA experiment")
    choice_kind: ClassVar[str] = "config"

    @classmethod
    def named(cls, choice_id: str) -> Any:
        """An instance of the config registered as ``choice_id``, with a clear error for an unknown id."""
        known = cls.get_known_choices()  # type: ignore[attr-defined]
        if choice_id not in known:
            raise ValueError(f"unknown {cls.choice_kind} {choice_id!r}; registered: {sorted(known)}")
        return known[choice_id]()
