"""What a policy needs to act, saved with its checkpoint: ``policy_settings.json`` (docs/checkpoint_format.md).

Training knows how a model sees and acts -- which cameras in which order, how big their frames were (as recorded,
and as resized for the model), whether it
was trained on random crops (so it must be served centre-cropped), its state input, its head and chunk, how many
actions of a chunk to execute, the gripper convention of its actions. The trainer writes these settings beside
``config.json`` and every consumer (``predict_action`` through the processor, :class:`prismatic.serving.Policy`,
the server's ``/metadata``, :class:`~prismatic.serving.client.OpenLoopChunks`, the Meta-World and LIBERO harnesses)
reads them, so nothing training already knew is typed again by hand. A released checkpoint has no such file: it
gets :meth:`PolicySettings.from_model_config`, the release's behaviour.

The one place where a training-time random step maps to its inference counterpart is :meth:`inference_view`:
random resized crops of area ``crop_area`` (SPEC §5) become the centre crop of that area.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from prismatic.vla.image_ops import DEFAULT_CROP_AREA, ImageLike, center_crop

POLICY_SETTINGS_FILE = "policy_settings.json"
SETTINGS_VERSION = 2  # 2: cameras[].recorded
#: gripper conventions of the actions a model outputs (after un-normalization)
GRIPPER_CONVENTIONS = {
    # SPEC §3: the 7-D end-effector convention every registered dataset is standardized to
    "absolute_open_1": "absolute gripper command in [0, 1], 1 = open, 0 = closed",
    # a dataset standardized otherwise (or without a gripper dimension): the harness passes it on unchanged
    "raw": "the dataset's own values, passed to the robot unchanged",
}
#: camera names in the order the model's patches are concatenated (``camera_views`` of the training config)
CAMERA_NAMES = ("primary", "secondary", "wrist")
#: the views a checkpoint without settings is taken to see, by ``num_images_in_input`` (OpenVLA-OFT's order)
DEFAULT_VIEW_ORDER = ("primary", "wrist", "secondary")


@dataclass(frozen=True)
class CameraSettings:
    """One camera view: its name (``primary`` / ``secondary`` / ``wrist``), the ``[H, W]`` that the data
    pipeline resized its frames to before the image processor (lanczos3, antialiased: SPEC §5), and ``recorded``,
    the ``[H, W]`` of the frames as the training data stores them (None: unknown, or the datasets' sizes differ),
    the size a simulator should render at to show the policy the frames it learned from."""

    name: str = "primary"
    resize: tuple[int, int] = (224, 224)
    recorded: tuple[int, int] | None = None


@dataclass(frozen=True)
class PolicySettings:
    """The settings of one checkpoint; see the module docstring. ``execute_steps`` is the recommended number of
    actions of each ``action_chunk`` to execute open-loop per query (all of them unless training said otherwise).
    ``unnorm_key`` is the default statistics key (the run's dataset when it had one); ``proprio_key`` the key whose
    ``proprio`` statistics normalize the state (None: the same as the actions')."""

    cameras: tuple[CameraSettings, ...] = (CameraSettings(),)
    center_crop: bool = False
    crop_area: float = DEFAULT_CROP_AREA
    proprio_dim: int = 0
    proprio_key: str | None = None
    unnorm_key: str | None = None
    action_head: str = "tokens"
    action_chunk: int = 1
    execute_steps: int = 1
    gripper: str = "absolute_open_1"
    version: int = SETTINGS_VERSION

    def __post_init__(self) -> None:
        names = [c.name for c in self.cameras]
        if not names or any(n not in CAMERA_NAMES for n in names) or len(set(names)) != len(names):
            raise ValueError(f"policy settings: cameras must be distinct names from {CAMERA_NAMES}, got {names}")
        if not 0.0 < self.crop_area <= 1.0:
            raise ValueError(f"policy settings: crop_area must lie in (0, 1], got {self.crop_area}")
        if self.action_chunk < 1 or not 1 <= self.execute_steps <= self.action_chunk:
            raise ValueError(f"policy settings: execute_steps must be between 1 and action_chunk "
                             f"({self.action_chunk}), got {self.execute_steps}")
        if self.gripper not in GRIPPER_CONVENTIONS:
            raise ValueError(f"policy settings: unknown gripper convention {self.gripper!r}; use one of "
                             f"{sorted(GRIPPER_CONVENTIONS)}")
        if self.version > SETTINGS_VERSION:
            raise ValueError(f"policy settings version {self.version} is newer than this code's "
                             f"({SETTINGS_VERSION}); upgrade the prismatic package")

    # === Where settings come from ===
    @classmethod
    def from_model_config(cls, config: Any) -> "PolicySettings":
        """The settings a checkpoint without the file gets: what its ``config.json`` says, the release's defaults
        for the rest (no crop, every action of a chunk executed, the primary camera first, then the wrist)."""
        n_images = int(getattr(config, "num_images_in_input", 1) or 1)
        size = int((getattr(config, "image_sizes", None) or [224])[0])
        chunk = int(getattr(config, "action_chunk", 1) or 1)
        if n_images > len(DEFAULT_VIEW_ORDER):
            raise ValueError(f"config.json has num_images_in_input={n_images}; at most {len(DEFAULT_VIEW_ORDER)} "
                             f"camera views are known ({DEFAULT_VIEW_ORDER})")
        return cls(cameras=tuple(CameraSettings(n, (size, size)) for n in DEFAULT_VIEW_ORDER[:n_images]),
                   proprio_dim=int(getattr(config, "proprio_dim", 0) or 0),
                   action_head=str(getattr(config, "action_head", "tokens")), action_chunk=chunk, execute_steps=chunk)

    @classmethod
    def from_training(cls, *, camera_views: Sequence[str], image_size: int, image_aug: bool, proprio_dim: int,
                      action_head: str, action_chunk: int, execute_steps: int | None,
                      dataset_names: Sequence[str], gripper: str = "absolute_open_1",
                      recorded: Mapping[str, tuple[int, int] | None] | None = None) -> "PolicySettings":
        """The settings a training run implies (``execute_steps`` None: the whole chunk; ``recorded``: each view's
        stored frame size). A run on one dataset makes it the default ``unnorm_key`` and the state's
        normalization key."""
        key = dataset_names[0] if len(dataset_names) == 1 else None
        sizes = recorded or {}
        return cls(cameras=tuple(CameraSettings(v, (image_size, image_size), _size(sizes.get(v)))
                                 for v in camera_views),
                   center_crop=bool(image_aug), proprio_dim=int(proprio_dim),
                   proprio_key=key if proprio_dim else None, unnorm_key=key, action_head=action_head,
                   action_chunk=int(action_chunk), execute_steps=int(execute_steps or action_chunk), gripper=gripper)

    # === The file ===
    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["cameras"] = [{"name": c.name, "resize": list(c.resize),
                           "recorded": None if c.recorded is None else list(c.recorded)} for c in self.cameras]
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "policy settings") -> "PolicySettings":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{source}: unknown fields {unknown}; the known ones are {sorted(known)}")
        values = dict(data)
        if "cameras" in values:
            values["cameras"] = tuple(CameraSettings(str(c["name"]), _size(c.get("resize", (224, 224))),
                                                     _size(c.get("recorded")))
                                      for c in values["cameras"])
        return cls(**values)

    def save(self, directory: str | os.PathLike) -> Path:
        path = Path(directory) / POLICY_SETTINGS_FILE
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return path

    @classmethod
    def load(cls, directory: str | os.PathLike) -> "PolicySettings | None":
        """The directory's settings, or None when it has no ``policy_settings.json`` (a released checkpoint)."""
        path = Path(directory) / POLICY_SETTINGS_FILE
        if not path.is_file():
            return None
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path} is not valid JSON ({exc}); re-export the checkpoint or delete the file to use "
                             f"the release's defaults") from None
        return cls.from_dict(data, source=str(path))

    # === Checks and overrides ===
    def check_model_config(self, config: Any, source: str = POLICY_SETTINGS_FILE) -> None:
        """Refuse settings that contradict the model's ``config.json`` (cameras, chunk, head, state), naming both."""
        implied = PolicySettings.from_model_config(config)
        pairs = {"number of cameras": (len(self.cameras), len(implied.cameras)),
                 "action_chunk": (self.action_chunk, implied.action_chunk),
                 "action_head": (self.action_head, implied.action_head),
                 "proprio_dim": (self.proprio_dim, implied.proprio_dim)}
        wrong = {k: v for k, v in pairs.items() if v[0] != v[1]}
        if wrong:
            listed = "; ".join(f"{k}: {source} says {a!r}, config.json says {b!r}" for k, (a, b) in wrong.items())
            raise ValueError(f"the checkpoint's policy settings contradict its model config ({listed}); re-export "
                             f"the checkpoint with scripts/export_hf.py, or fix or delete {source}")

    def override(self, **changes: Any) -> tuple["PolicySettings", dict[str, tuple[Any, Any]]]:
        """These settings with ``changes`` applied (``None`` values skipped), and ``{field: (was, now)}`` for each
        that differs, so a caller can log what a flag overrode."""
        changes = {k: v for k, v in changes.items() if v is not None}
        changed = {k: (getattr(self, k), v) for k, v in changes.items() if getattr(self, k) != v}
        return (dataclasses.replace(self, **changes) if changed else self), changed

    # === Inference ===
    @property
    def camera_names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def recorded_size(self, camera: str | None = None) -> tuple[int, int] | None:
        """The stored frame size of ``camera`` (default: the first view), None when the settings do not know it."""
        for c in self.cameras:
            if camera is None or c.name == camera:
                return c.recorded
        return None

    def inference_view(self, image: ImageLike) -> ImageLike:
        """A camera frame as inference must show it: the centre crop of ``crop_area`` for a model trained on random
        crops of that area (the deterministic counterpart of training's augmentation), else unchanged."""
        return center_crop(image, self.crop_area) if self.center_crop else image


def _size(value: Any) -> tuple[int, int] | None:
    """An ``[H, W]`` pair from JSON or code as a tuple of ints (None stays None)."""
    if value is None:
        return None
    h, w = value
    return int(h), int(w)
