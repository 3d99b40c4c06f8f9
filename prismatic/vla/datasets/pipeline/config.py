"""The settings of a frame stream, declared once: :class:`DataConfig`.

:class:`~prismatic.vla.datasets.datasets.RLDSDataset` and
:func:`~prismatic.vla.datasets.pipeline.dataset.make_interleaved_dataset` both take one (or its fields as keyword
arguments), and the dataset's saved stream state records exactly :meth:`DataConfig.stream_state` plus the rank and
world size, so a resume refuses a stream built differently. Where the data lives (``data_dir``), which rank reads,
and the statistics to normalize with are arguments of the builders, not settings of the stream.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any, Optional

from prismatic.util.jsonable import to_jsonable
from prismatic.vla.normalization import NormalizationType

#: Fields that change the stream's speed or memory, never its content (left out of the saved state).
SPEED_ONLY_FIELDS = frozenset(
    {"traj_read_threads", "traj_transform_threads", "frame_transform_threads", "prefetch", "autotune", "ram_budget_gb"}
)


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """One stream of frames from a mixture (defaults: OpenVLA's, one primary camera at 224 px)."""

    data_mix: str | tuple[tuple[str, float], ...]  # a registered mixture, one dataset, or (dataset, weight) pairs
    resize_resolution: tuple[int, int] = (224, 224)  # (height, width) every camera is resized to
    shuffle_buffer_size: int = 100_000  # frames; each costs its encoded bytes (x cameras) of memory
    train: bool = True  # False: every dataset's val split once, in order, without augmentation
    image_aug: bool = False  # the release's random crop + colour jitter
    augment_kwargs: Optional[Mapping[str, Any]] = None  # overrides of the augmentation's settings
    seed: int = 7
    window_size: int = 1  # frames of history per sample
    future_action_window_size: int = 0  # actions after the current one (a chunk of K has K - 1)
    camera_views: tuple[str, ...] = ("primary",)  # of "primary", "secondary", "wrist"
    action_normalization_type: NormalizationType = NormalizationType.BOUNDS_Q99
    skip_unlabeled: bool = True  # drop episodes without a language instruction
    trajectory_cycle_length: int = 8  # trajectories per dataset whose frames interleave before the shuffle buffer
    # Speed and memory only (SPEED_ONLY_FIELDS): totals, split across datasets by weight.
    traj_read_threads: int = 8
    traj_transform_threads: int = 8
    frame_transform_threads: int = 8
    prefetch: int = 8
    autotune: bool = False  # tf.data autotuning (it can grow buffers; ram_budget_gb caps it)
    ram_budget_gb: Optional[float] = None

    def __post_init__(self) -> None:
        # Normalize the forms a caller may pass (a list mixture, an int size, a string type), so two configs of
        # the same stream compare equal and the state is JSON.
        mix = self.data_mix
        if not isinstance(mix, str):
            mix = tuple((str(n), float(w)) for n, w in mix)
        size = self.resize_resolution
        size = (int(size), int(size)) if isinstance(size, int) else tuple(int(s) for s in size)
        if len(size) != 2:
            raise ValueError(f"resize_resolution must be one size or (height, width), got {self.resize_resolution!r}")
        if isinstance(self.camera_views, str):
            raise ValueError(f"camera_views must be a list of cameras, got the string {self.camera_views!r}")
        object.__setattr__(self, "data_mix", mix)
        object.__setattr__(self, "resize_resolution", size)
        object.__setattr__(self, "camera_views", tuple(str(c) for c in self.camera_views))
        object.__setattr__(self, "action_normalization_type", NormalizationType(self.action_normalization_type))
        if self.augment_kwargs is not None:
            object.__setattr__(self, "augment_kwargs", dict(self.augment_kwargs))

    @classmethod
    def from_kwargs(cls, data_mix: str | Sequence[tuple[str, float]], **settings: Any) -> DataConfig:
        """``DataConfig(data_mix, **settings)``, with an error that lists the valid settings for an unknown one."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(settings) - names)
        if unknown:
            raise TypeError(f"unknown data pipeline settings {unknown}; the settings are {sorted(names - {'data_mix'})}")
        return cls(data_mix=data_mix, **settings)  # type: ignore[arg-type]

    def stream_state(self) -> dict[str, Any]:
        """The fields that define the stream's content, JSON-serializable (what a saved position is valid for)."""
        state: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            if f.name in SPEED_ONLY_FIELDS:
                continue
            value = getattr(self, f.name)
            if f.name == "data_mix" and not isinstance(value, str):
                value = [[n, w] for n, w in value]
            elif isinstance(value, tuple):
                value = list(value)
            elif isinstance(value, NormalizationType):
                value = value.value
            elif isinstance(value, Mapping):
                value = to_jsonable({str(k): v for k, v in sorted(value.items())}, default=str)
            state[f.name] = value
        return state
