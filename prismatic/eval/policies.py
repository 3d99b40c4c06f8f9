"""Policies for closed-loop evaluation: the ``act_batch(images, instructions) -> [B, action_dim]`` protocol of
:func:`prismatic.eval.metaworld.evaluate.evaluate`, served by a model in this process or by a policy server.

Both say which optional inputs their model takes (``needs_wrist``, ``needs_proprio``, read off
:attr:`Policy.inputs <prismatic.serving.policy.Policy.inputs>` or the server's ``/metadata`` ``inputs``), so the
harness renders the wrist camera and passes the robot state only for models trained with them, and what its
checkpoint's policy settings are (``settings``, ``execute_steps``: :mod:`prismatic.vla.policy_settings`), so the
harness executes as many actions of a chunk as training recommended.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from prismatic.serving.client import PolicyClient, PolicyServerError
from prismatic.serving.policy import Policy
from prismatic.vla.policy_settings import PolicySettings


def _extras(n: int, wrist_images: Optional[Sequence[np.ndarray]], proprios: Optional[Sequence[np.ndarray]]
            ) -> tuple[list[Any], list[Any]]:
    """One wrist frame and one state (or ``None``) per observation."""
    wrists = list(wrist_images) if wrist_images is not None else [None] * n
    states = list(proprios) if proprios is not None else [None] * n
    return wrists, states


class _AsksForInputs:
    """``needs_wrist`` / ``needs_proprio`` from the model's ``inputs`` (the names ``/metadata`` uses), and
    ``execute_steps`` from its policy settings (None: a server that does not say; execute whole chunks)."""

    inputs: Mapping[str, str]
    settings: Optional[PolicySettings]

    @property
    def execute_steps(self) -> Optional[int]:
        return None if self.settings is None else self.settings.execute_steps

    @property
    def needs_wrist(self) -> bool:
        return "image_wrist" in self.inputs

    @property
    def needs_proprio(self) -> bool:
        return "proprio" in self.inputs


class InProcessPolicy(_AsksForInputs):
    """The model's batched ``predict_action``, through the same :class:`~prismatic.serving.policy.Policy` (image
    checks, the checkpoint's policy settings, state normalization) that the server uses. ``center_crop`` /
    ``execute_steps`` override the checkpoint's settings; ``unnorm_key`` None: the checkpoint's default."""

    def __init__(self, model: Any, processor: Any, unnorm_key: str | None = None, center_crop: bool | None = None,
                 compile: bool = False, execute_steps: int | None = None) -> None:
        self.policy = Policy(model, processor, center_crop=center_crop, execute_steps=execute_steps, compile=compile)
        self.unnorm_key = unnorm_key

    @property
    def settings(self) -> PolicySettings:
        return self.policy.settings

    @property
    def inputs(self) -> dict[str, str]:
        """The model's inputs, as ``/metadata`` would name them (``image``, ``instruction``, ``image_wrist``, ...)."""
        return self.policy.inputs

    def warmup(self) -> float:
        """The policy's warm-up (and a compiled one's compilation) in this thread, where :meth:`act_batch` runs."""
        return self.policy.warmup(in_worker=False)

    def act_batch(self, images: list[np.ndarray], instructions: list[str],
                  wrist_images: Optional[Sequence[np.ndarray]] = None,
                  proprios: Optional[Sequence[np.ndarray]] = None) -> np.ndarray:
        return self.policy.predict(images, instructions, self.unnorm_key, wrist_images=wrist_images,
                                   proprios=proprios)


class RemotePolicy(_AsksForInputs):
    """One ``POST /act`` per observation (concurrently, as several robots would), through :class:`PolicyClient`.

    The model's inputs and policy settings come from the server's ``/metadata`` (asked once, on first use); a server
    that does not list them, or has no ``/metadata`` at all (the released one), is taken to want the image and the
    instruction only, with no settings.
    """

    def __init__(self, url: str, unnorm_key: str | None = None, api_key: str | None = None, max_concurrency: int = 8):
        self.client = PolicyClient(url, api_key=api_key)
        self.unnorm_key = unnorm_key
        self._pool = ThreadPoolExecutor(max_workers=max_concurrency)
        self._metadata: Optional[Mapping[str, Any]] = None

    @property
    def metadata(self) -> Mapping[str, Any]:
        """The server's ``/metadata`` (empty from a server without the route), fetched once."""
        if self._metadata is None:
            try:
                self._metadata = self.client.metadata()
            except PolicyServerError as exc:
                if exc.status != 404:
                    raise
                self._metadata = {}
        return self._metadata

    @property
    def inputs(self) -> Mapping[str, str]:
        return self.metadata.get("inputs") or {"image": "", "instruction": ""}

    @property
    def settings(self) -> Optional[PolicySettings]:
        """The served checkpoint's policy settings (``/metadata``), or None from a server that does not send them."""
        saved = self.metadata.get("policy_settings")
        return PolicySettings.from_dict(saved, source="/metadata policy_settings") if saved else None

    def act_batch(self, images: list[np.ndarray], instructions: list[str],
                  wrist_images: Optional[Sequence[np.ndarray]] = None,
                  proprios: Optional[Sequence[np.ndarray]] = None) -> np.ndarray:
        wrists, states = _extras(len(images), wrist_images, proprios)
        futures = [self._pool.submit(self.client.act, img, text, self.unnorm_key, image_wrist=w, proprio=s)
                   for img, text, w, s in zip(images, instructions, wrists, states)]
        return np.stack([f.result() for f in futures])

    def close(self) -> None:
        self._pool.shutdown()
        self.client.close()
