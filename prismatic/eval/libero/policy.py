"""The policy side of the LIBERO harness: a small protocol, adapters for the project's policies, and how the
evaluation settings (crop, chunk execution, statistics key, gripper convention) are resolved.

Any object with ``act(image, instruction, *, unnorm_key, wrist_image, proprio) -> (D,) or (K, D)`` is a policy.
Optional attributes say what else it offers: ``needs_wrist`` / ``needs_proprio`` (extra inputs), ``unnorm_keys``
(the statistics keys it knows), ``action_chunk``, ``crops_images`` (whether it centre-crops frames itself) and
``settings`` (a checkpoint's policy settings: an object or a mapping with ``center_crop``, ``crop_area``,
``execute_steps``, ``unnorm_key``, ``gripper``, ``cameras[i].resize``). :class:`EvalPolicyAdapter` gives the
project's :class:`~prismatic.eval.policies.InProcessPolicy` and :class:`~prismatic.eval.policies.RemotePolicy`
that shape. A test implements the protocol with a scripted policy.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Mapping, Optional, Protocol, Sequence

import numpy as np

from prismatic.eval.libero.preprocess import GRIPPER_OPEN_1, GRIPPER_RAW
from prismatic.eval.libero.suites import CAMERA_SIZE, base_suite, max_steps_for
from prismatic.vla.image_ops import DEFAULT_CROP_AREA

#: the release's settle time and no-op action (arm still, gripper open in LIBERO's -1 = open convention)
NUM_STEPS_WAIT = 10
NOOP_ACTION = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0)
#: the release's model input size, for policies that do not say theirs
DEFAULT_IMAGE_SIZE = (224, 224)


class LiberoPolicy(Protocol):
    """What the harness needs of a policy (see the module docstring for the optional attributes)."""

    def act(self, image: np.ndarray, instruction: str, *, unnorm_key: Optional[str] = None,
            wrist_image: Optional[np.ndarray] = None, proprio: Optional[np.ndarray] = None) -> np.ndarray:
        """The action ``(D,)``, or a chunk ``(K, D)``, for one prepared observation."""


def setting(settings: Any, name: str, default: Any = None) -> Any:
    """Field ``name`` of a checkpoint's policy settings, whether an object (``PolicySettings``) or a mapping (as
    ``/metadata`` would send it); ``default`` when absent or None."""
    if settings is None:
        return default
    value = settings.get(name) if isinstance(settings, Mapping) else getattr(settings, name, None)
    return default if value is None else value


class EvalPolicyAdapter:
    """A :class:`~prismatic.eval.policies.InProcessPolicy` or :class:`~prismatic.eval.policies.RemotePolicy` (the
    ``act_batch`` protocol of the Meta-World harness) as a :class:`LiberoPolicy`: one observation per call, what it
    knows read off its :class:`~prismatic.serving.policy.Policy` or the server's ``/metadata``."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy

    def _inner(self) -> Any:
        return getattr(self.policy, "policy", None)  # InProcessPolicy's serving Policy

    def _meta(self) -> Mapping[str, Any]:
        """RemotePolicy's ``/metadata`` (fetched once, empty from the released server); nothing in-process."""
        meta = getattr(self.policy, "metadata", None)
        return meta if isinstance(meta, Mapping) else {}

    def _ask(self, name: str) -> Any:
        for source in (self.policy, self._inner()):
            if source is not None and getattr(source, name, None) is not None:
                return getattr(source, name)
        return self._meta().get(name)

    @property
    def needs_wrist(self) -> bool:
        return bool(getattr(self.policy, "needs_wrist", False))

    @property
    def needs_proprio(self) -> bool:
        return bool(getattr(self.policy, "needs_proprio", False))

    @property
    def unnorm_keys(self) -> Optional[list[str]]:
        keys = self._ask("unnorm_keys")
        return None if keys is None else list(keys)

    @property
    def action_chunk(self) -> Optional[int]:
        chunk = self._ask("action_chunk")
        return None if chunk is None else int(chunk)

    @property
    def crops_images(self) -> bool:
        return bool(self._ask("center_crop"))

    @property
    def settings(self) -> Any:
        """The checkpoint's policy settings (RemotePolicy reads them off ``/metadata``)."""
        return self._ask("settings")

    def act(self, image: np.ndarray, instruction: str, *, unnorm_key: Optional[str] = None,
            wrist_image: Optional[np.ndarray] = None, proprio: Optional[np.ndarray] = None) -> np.ndarray:
        self.policy.unnorm_key = unnorm_key
        actions = self.policy.act_batch([image], [instruction],
                                        wrist_images=None if wrist_image is None else [wrist_image],
                                        proprios=None if proprio is None else [proprio])
        return np.asarray(actions)[0]

    def close(self) -> None:
        close = getattr(self.policy, "close", None)
        if close is not None:
            close()


def load_in_process_policy(checkpoint: Any, dtype: Any = None, device: Any = "cpu") -> tuple[EvalPolicyAdapter, bool]:
    """A checkpoint (directory or hub id) as the harness's policy, in this process, and whether its settings ask
    for the release's centre crop. The harness applies that crop itself, pixel for pixel, so the in-process Policy
    crops nothing (``scripts/eval_libero.py`` and the LIBERO quick start both load this way)."""
    from prismatic.eval.policies import InProcessPolicy
    from prismatic.models.checkpoint import load_checkpoint

    model, processor = load_checkpoint(checkpoint, dtype=dtype, device=device)
    crop = bool(getattr(getattr(model, "policy_settings", None), "center_crop", False))
    return EvalPolicyAdapter(InProcessPolicy(model.eval(), processor, center_crop=False)), crop


@dataclass(frozen=True)
class EvalProtocol:
    """Everything that decides an episode, resolved once per evaluation and saved with its results.

    ``harness_crops``: the harness applies the release's centre crop; ``policy_crops``: the policy does it itself
    (then the harness does not crop again). ``execute_steps`` None: every action of each chunk (OFT's default).
    ``camera_size``: the simulator's square camera resolution, the release's 256 unless a model was trained on
    frames rendered at another (the CPU-trained LIBERO-Object quick start: 128; its policy settings say so)."""

    suite: str
    unnorm_key: Optional[str]
    harness_crops: bool
    policy_crops: bool
    crop_area: float
    execute_steps: Optional[int]
    gripper: str
    image_size: tuple[int, int]
    wrist: bool
    proprio: bool
    max_steps: int
    num_steps_wait: int = NUM_STEPS_WAIT
    camera_size: int = CAMERA_SIZE

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["image_size"] = list(self.image_size)
        return out


def resolve_unnorm_key(suite: str, keys: Optional[Sequence[str]], explicit: Optional[str] = None,
                       from_settings: Optional[str] = None) -> Optional[str]:
    """The statistics key: ``explicit``; else the suite's name, then ``<suite>_no_noops`` (the release's fallback),
    then the same for the suite a LIBERO-PRO suite perturbs; else the checkpoint's own default; else a model's only
    key. A ``ValueError`` lists the valid keys when none fits. ``keys`` None (a server that does not list them):
    ``explicit``, the settings' key, or the suite's name."""
    if keys is None:
        return explicit or from_settings or suite
    known = list(keys)
    if explicit is not None:
        if explicit not in known:
            raise ValueError(f"unnorm_key {explicit!r} is not one of the model's statistics keys: {known}")
        return explicit
    base = base_suite(suite)
    candidates = [suite, f"{suite}_no_noops"] + ([base, f"{base}_no_noops"] if base and base != suite else [])
    for key in candidates:
        if key in known:
            return key
    if from_settings in known:
        return from_settings
    if len(known) == 1:
        return known[0]
    raise ValueError(f"the model has no statistics for suite {suite!r} (tried {candidates}); pass unnorm_key "
                     f"(--unnorm-key) as one of {known}")


def _first_camera(settings: Any, field: str) -> Any:
    """``field`` of the settings' first camera (a PolicySettings or a server's JSON of it), None when absent."""
    cameras = setting(settings, "cameras")
    if not cameras:
        return None
    first = cameras[0]
    return first.get(field) if isinstance(first, Mapping) else getattr(first, field, None)


def recorded_camera_size(settings: Any) -> Optional[int]:
    """The square size of the first camera's frames as the policy's training data stored them (policy settings'
    ``cameras[0].recorded``), None when the settings do not say or the frames were not square."""
    size = _first_camera(settings, "recorded")
    return int(size[0]) if size and int(size[0]) == int(size[1]) else None


def _input_size(settings: Any) -> tuple[int, int]:
    """The first camera's ``resize`` in the settings (the size training resized frames to), else 224 x 224."""
    resize = _first_camera(settings, "resize")
    return (int(resize[0]), int(resize[1])) if resize else DEFAULT_IMAGE_SIZE


def resolve_protocol(policy: Any, suite: str, *, center_crop: Optional[bool] = None,
                     execute_steps: Optional[int] = None, unnorm_key: Optional[str] = None,
                     gripper: Optional[str] = None, max_steps: Optional[int] = None,
                     num_steps_wait: int = NUM_STEPS_WAIT, camera_size: Optional[int] = None) -> EvalProtocol:
    """The evaluation's settings: each explicit argument wins; ``None`` asks the policy (its ``settings``, then
    what it reports), then falls back to the release's default (no crop, whole chunks, ``absolute_open_1``, 256 px
    cameras; a policy whose data was recorded at another square size is rendered at that size).

    A policy that crops its frames itself (``crops_images``) is not cropped again; asking for no crop from one that
    crops raises, since the two cannot both hold."""
    settings = getattr(policy, "settings", None)
    policy_crops = bool(getattr(policy, "crops_images", False))
    want_crop = center_crop if center_crop is not None else bool(setting(settings, "center_crop", policy_crops))
    if center_crop is False and policy_crops:
        raise ValueError("center_crop=False was asked, but the policy centre-crops its frames itself (its server or "
                         "Policy was started with center_crop); restart it without, or drop --no-center-crop")
    steps = execute_steps if execute_steps is not None else setting(settings, "execute_steps")
    chunk = getattr(policy, "action_chunk", None)
    if steps is not None and (steps < 1 or (chunk is not None and steps > chunk)):
        raise ValueError(f"execute_steps must be between 1 and the policy's chunk ({chunk}), got {steps}")
    if camera_size is None:
        camera_size = recorded_camera_size(settings) or CAMERA_SIZE
    if camera_size < 16:
        raise ValueError(f"camera_size is the simulator's camera resolution in pixels (the release's {CAMERA_SIZE}), "
                         f"got {camera_size}")
    grip = gripper if gripper is not None else setting(settings, "gripper", GRIPPER_OPEN_1)
    if grip not in (GRIPPER_OPEN_1, GRIPPER_RAW):
        raise ValueError(f"unknown gripper convention {grip!r}; use {GRIPPER_OPEN_1!r} or {GRIPPER_RAW!r}")
    key = resolve_unnorm_key(suite, getattr(policy, "unnorm_keys", None), unnorm_key,
                             setting(settings, "unnorm_key"))
    return EvalProtocol(suite=suite, unnorm_key=key, harness_crops=want_crop and not policy_crops,
                        policy_crops=policy_crops, crop_area=float(setting(settings, "crop_area", DEFAULT_CROP_AREA)),
                        execute_steps=None if steps is None else int(steps), gripper=grip,
                        image_size=_input_size(settings), wrist=bool(getattr(policy, "needs_wrist", False)),
                        proprio=bool(getattr(policy, "needs_proprio", False)),
                        max_steps=max_steps_for(suite, max_steps), num_steps_wait=num_steps_wait,
                        camera_size=int(camera_size))
