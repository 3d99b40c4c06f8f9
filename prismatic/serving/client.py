"""``PolicyClient``: the robot side of the policy server, with only ``requests``, ``json_numpy`` and ``numpy``.

It speaks SPEC §6 (so it also works against the released server, whose reply is json_numpy-encoded), retries with
exponential backoff when the server can't be reached (it is starting, restarting, or the network blipped), and
raises :class:`PolicyServerError` carrying the server's JSON error for any 4xx / 5xx, without retrying those.
"""

from __future__ import annotations

import json
import time
from typing import Any

import json_numpy
import numpy as np
import requests

API_KEY_HEADER = "X-API-Key"  # the header prismatic.serving.app reads (kept here so the client needs no server code)


class PolicyServerError(RuntimeError):
    """The server refused a request: ``status`` is the HTTP code and ``error`` the server's explanation."""

    def __init__(self, status: int, error: str, url: str) -> None:
        super().__init__(f"policy server answered {status} for {url}: {error}")
        self.status, self.error, self.url = status, error, url


class PolicyClient:
    """Client for ``POST /act``, ``GET /health`` and ``GET /metadata``.

    ``url`` is the server's base address (``http://127.0.0.1:8000``; a trailing ``/act`` is dropped). Connection
    failures are retried ``max_retries`` times, waiting ``backoff_s * 2**attempt`` (at most ``max_backoff_s``)
    between tries; timeouts while waiting for an answer and HTTP errors are not retried.
    """

    def __init__(
        self,
        url: str = "http://127.0.0.1:8000",
        api_key: str | None = None,
        timeout: float = 30.0,
        max_retries: int = 3,
        backoff_s: float = 0.25,
        max_backoff_s: float = 4.0,
        session: requests.Session | None = None,
    ) -> None:
        url = url.rstrip("/")
        self.url = url[: -len("/act")] if url.endswith("/act") else url
        self.timeout = timeout
        self.max_retries = max_retries
        self.backoff_s = backoff_s
        self.max_backoff_s = max_backoff_s
        self.session = session or requests.Session()
        self.headers = {"Content-Type": "application/json"}
        if api_key is not None:
            self.headers[API_KEY_HEADER] = api_key

    def act(self, image: Any, instruction: str, unnorm_key: str | None = None, image_wrist: Any = None,
            proprio: Any = None) -> np.ndarray:
        """The action (float64, ``(action_dim,)``; ``(K, action_dim)`` from a chunked model) for one RGB frame
        (uint8 ``H x W x 3`` array or PIL image), with the wrist frame and the raw robot state for models that take
        them (``metadata()["inputs"]``)."""
        payload: dict[str, Any] = {"image": _rgb(image, "image"), "instruction": instruction}
        if image_wrist is not None:
            payload["image_wrist"] = _rgb(image_wrist, "image_wrist")
        if proprio is not None:
            payload["proprio"] = np.asarray(proprio, dtype=np.float64).tolist()
        if unnorm_key is not None:
            payload["unnorm_key"] = unnorm_key
        reply = self._request("POST", "/act", data=json_numpy.dumps(payload))
        return np.asarray(reply, dtype=np.float64)

    def health(self) -> dict[str, Any]:
        return self._request("GET", "/health")

    def metadata(self) -> dict[str, Any]:
        """Model id, ``unnorm_keys``, action dimension per key, precision and the server's limits."""
        return self._request("GET", "/metadata")

    def close(self) -> None:
        self.session.close()

    def __enter__(self) -> "PolicyClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _request(self, method: str, path: str, data: str | None = None) -> Any:
        url = self.url + path
        for attempt in range(self.max_retries + 1):
            try:
                response = self.session.request(method, url, data=data, headers=self.headers, timeout=self.timeout)
                break
            except requests.exceptions.ConnectionError:
                if attempt == self.max_retries:
                    raise
                time.sleep(min(self.backoff_s * 2**attempt, self.max_backoff_s))
        if response.status_code >= 400:
            raise PolicyServerError(response.status_code, _error_text(response), url)
        try:
            return json_numpy.loads(response.text)  # a plain JSON array, or the release's json_numpy dict
        except (json.JSONDecodeError, ValueError) as exc:
            raise PolicyServerError(response.status_code, f"reply is not JSON ({exc}): {response.text[:200]!r}",
                                    url) from None


def _rgb(image: Any, name: str) -> np.ndarray:
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[-1] != 3:
        raise ValueError(f"{name} must be a uint8 H x W x 3 RGB array, got dtype {image.dtype} and shape "
                         f"{image.shape}")
    return np.ascontiguousarray(image)


def _error_text(response: requests.Response) -> str:
    """The server's ``{"error": ...}`` message, or the start of whatever else it sent."""
    try:
        body = response.json()
    except ValueError:
        return response.text[:500] or response.reason
    if isinstance(body, dict) and "error" in body:
        return str(body["error"])
    if isinstance(body, dict) and "detail" in body:
        return str(body["detail"])
    return str(body)[:500]


class ChunkBuffer:
    """The actions a chunked policy's answers leave to execute, one step at a time.

    Each chunk's first ``execute_steps`` actions (default: all) are executed open-loop; then :attr:`needs_query`
    says to push the policy's next chunk. With ``ensemble=True`` the action executed at a step is the mean of the
    predictions for that step of every chunk pushed so far that covers it (ACT's temporal ensembling with equal
    weights, at the query rate the policy already has): with 8-step chunks executing 4, the current chunk's and the
    one before's. A ``(action_dim,)`` answer is a chunk of one.
    """

    def __init__(self, execute_steps: int | None = None, ensemble: bool = False) -> None:
        if execute_steps is not None and execute_steps < 1:
            raise ValueError(f"execute_steps must be >= 1, got {execute_steps}")
        self.execute_steps, self.ensemble = execute_steps, ensemble
        self.reset()

    @property
    def needs_query(self) -> bool:
        return self._left == 0

    def push(self, chunk: Any) -> None:
        """The policy's answer at the current step: ``[K, D]`` (or ``(D,)``)."""
        chunk = np.asarray(chunk)
        chunk = chunk[None] if chunk.ndim == 1 else chunk
        if self.execute_steps is not None and self.execute_steps > len(chunk):
            raise ValueError(f"execute_steps={self.execute_steps} exceeds the policy's chunk of {len(chunk)}")
        kept = [(t, c) for t, c in self._chunks if t + len(c) > self._step] if self.ensemble else []
        self._chunks = kept + [(self._step, chunk)]
        self._left = self.execute_steps or len(chunk)

    def pop(self) -> np.ndarray:
        """The action for the current step; the step then advances."""
        if self._left == 0:
            raise RuntimeError("no action left in the chunk: push the policy's next answer first")
        predictions = [c[self._step - t] for t, c in self._chunks if t <= self._step < t + len(c)]
        self._step, self._left = self._step + 1, self._left - 1
        return predictions[0] if len(predictions) == 1 else np.mean(predictions, axis=0)

    def reset(self) -> None:
        """Forget every chunk (a new episode, or a replanning event)."""
        self._chunks: list[tuple[int, np.ndarray]] = []
        self._step = self._left = 0


class OpenLoopChunks:
    """Steps through a chunked policy's answers, querying it when the current chunk's ``execute_steps`` actions are
    spent (see :class:`ChunkBuffer`, which holds them; ``ensemble`` averages overlapping chunks).

        stepper = OpenLoopChunks.from_server(client, lambda: client.act(camera.read(), "pick up the cup"))
        while running: robot.apply(stepper.next_action())

    :meth:`from_server` executes as many actions per chunk as the served checkpoint's policy settings recommend
    (``/metadata`` ``execute_steps``); ``execute_steps=N`` overrides them.
    """

    def __init__(self, query: Any, execute_steps: int | None = None, ensemble: bool = False) -> None:
        self.query, self.buffer = query, ChunkBuffer(execute_steps, ensemble)

    @classmethod
    def from_server(cls, client: "PolicyClient", query: Any, execute_steps: int | None = None,
                    ensemble: bool = False) -> "OpenLoopChunks":
        """``execute_steps`` None: the served checkpoint's (``/metadata``; a server that does not say: all K)."""
        if execute_steps is None:
            execute_steps = client.metadata().get("execute_steps")
        return cls(query, execute_steps, ensemble)

    def next_action(self) -> np.ndarray:
        if self.buffer.needs_query:
            self.buffer.push(np.asarray(self.query(), dtype=np.float64))
        return self.buffer.pop()

    def reset(self) -> None:
        """Drop what is left of the current chunk (a new episode, or a replanning event)."""
        self.buffer.reset()

