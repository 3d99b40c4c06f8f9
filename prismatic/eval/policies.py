"""Policies for closed-loop evaluation: the ``act_batch(images, instructions) -> [B, action_dim]`` protocol of
:func:`prismatic.eval.metaworld.evaluate.evaluate`, served by a model in this process or by a policy server.

Both say which optional inputs their model takes (``needs_wrist``, ``needs_proprio``, read off
:attr:`Policy.inputs <prismatic.serving.policy.Policy.inputs>` or the server's ``/metadata`` ``inputs``), so the
harness renders the wrist camera and passes the robot state only for models trained with them.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from prismatic.serving.client import PolicyClient
from prismatic.serving.policy import Policy


def _extras(n: int, wrist_images: Optional[Sequence[np.ndarray]], proprios: Optional[Sequence[np.ndarray]]
            ) -> tuple[list[Any], list[Any]]:
    """One wrist frame and one state (or ``None``) per observation."""
    wrists = list(wrist_images) if wrist_images is not None else [None] * n
    states = list(proprios) if proprios is not None else [None] * n
    return wrists, states


class _AsksForInputs:
    """``needs_wrist`` / ``needs_proprio`` from the model's ``inputs`` (the names ``/metadata`` uses)."""

    inputs: Mapping[str, str]

    @property
    def needs_wrist(self) -> bool:
        return "image_wrist" in self.inputs

    @property
    def needs_proprio(self) -> bool:
        return "proprio" in self.inputs


class InProcessPolicy(_AsksForInputs):
    """The model's batched ``predict_action``, through the same :class:`~prismatic.serving.policy.Policy` (image
    checks, optional centre crop, state normalization) that the server uses."""

    def __init__(self, model: Any, processor: Any, unnorm_key: str | None = None, center_crop: bool = False,
                 compile: bool = False) -> None:
        self.policy = Policy(model, processor, center_crop=center_crop, compile=compile)
        self.unnorm_key = unnorm_key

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

    The model's inputs come from the server's ``/metadata`` (asked once, on first use); a server that does not
    list them (the released one) is taken to want the image and the instruction only.
    """

    def __init__(self, url: str, unnorm_key: str | None = None, api_key: str | None = None, max_concurrency: int = 8):
        self.client = PolicyClient(url, api_key=api_key)
        self.unnorm_key = unnorm_key
        self._pool = ThreadPoolExecutor(max_workers=max_concurrency)
        self._inputs: Optional[Mapping[str, str]] = None

    @property
    def inputs(self) -> Mapping[str, str]:
        if self._inputs is None:
            self._inputs = self.client.metadata().get("inputs") or {"image": "", "instruction": ""}
        return self._inputs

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
