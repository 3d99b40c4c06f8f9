"""The model's side of ``policy_settings.json`` (:mod:`prismatic.vla.policy_settings`): read with the weights,
checked against ``config.json``, and the defaults (``unnorm_key``, the state's statistics) taken from it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prismatic.models.hub import resolve_checkpoint
from prismatic.vla.policy_settings import PolicySettings


def load_policy_settings(path_or_id: Any) -> PolicySettings | None:
    """The ``policy_settings.json`` of a checkpoint directory, or of a hub id's snapshot in the local cache (which
    ``from_pretrained`` has just read); None when there is none (a released checkpoint)."""
    directory = Path(str(path_or_id))
    if not directory.is_dir():
        try:
            directory = resolve_checkpoint(path_or_id, local_files_only=True)
        except (FileNotFoundError, OSError, ValueError):
            return None
    return PolicySettings.load(directory) if directory.is_dir() else None


class WithPolicySettings:
    """Mixed into :class:`~prismatic.models.modeling_prismatic.OpenVLAForActionPrediction` (a ``PreTrainedModel``
    with ``config`` and ``norm_stats``)."""

    config: Any
    norm_stats: dict[str, Any]

    @classmethod
    def from_pretrained(cls, pretrained_model_name_or_path: Any, *args: Any, **kwargs: Any) -> Any:
        """``PreTrainedModel.from_pretrained``, plus the directory's ``policy_settings.json`` when it has one (a
        contradiction with ``config.json`` is refused, naming both values)."""
        model = super().from_pretrained(pretrained_model_name_or_path, *args, **kwargs)  # type: ignore[misc]
        settings = load_policy_settings(pretrained_model_name_or_path)
        if settings is not None:
            model.policy_settings = settings
        return model

    @property
    def policy_settings(self) -> PolicySettings:
        """The checkpoint's settings; without a ``policy_settings.json``, what ``config.json`` implies with the
        release's defaults (:meth:`PolicySettings.from_model_config`)."""
        saved = self.__dict__.get("_policy_settings")
        return saved if saved is not None else PolicySettings.from_model_config(self.config)

    @policy_settings.setter
    def policy_settings(self, settings: PolicySettings | None) -> None:
        if settings is not None:
            settings.check_model_config(self.config)
        self.__dict__["_policy_settings"] = settings

    @property
    def has_policy_settings(self) -> bool:
        """Whether settings were loaded or set (and so are saved with the checkpoint), not only implied."""
        return self.__dict__.get("_policy_settings") is not None

    @property
    def default_unnorm_key(self) -> str | None:
        """The statistics key used when a caller names none: the settings' (a run on one dataset), else None."""
        return self.policy_settings.unnorm_key

    def proprio_key(self, unnorm_key: str) -> str:
        """The statistics key that normalizes the state: the one training used when the settings name it and the
        statistics hold it, else ``unnorm_key``'s."""
        key = self.policy_settings.proprio_key
        return key if key is not None and key in self.norm_stats else unnorm_key
