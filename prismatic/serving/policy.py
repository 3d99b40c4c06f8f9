"""A thread-safe policy: one OpenVLA model and its processor behind a queue, fed to the batched ``predict_action``.

Many request threads may call :meth:`Policy.act` at once. A single worker thread owns the model and the tokenizer
(HF fast tokenizers are not safe to call from several threads at once): it takes whatever requests are waiting, up
to ``max_batch_size``, groups them by ``unnorm_key`` and runs each group as one batch. A lone request is served at
once (no waiting window), so batching adds no latency for a single robot and raises throughput under load.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import torch

from prismatic.models.precision import part_precisions
from prismatic.vla.prompting import vla_prompt

logger = logging.getLogger(__name__)


class PolicyBusyError(RuntimeError):
    """The request queue is full; the caller should retry later (the server answers 503)."""


def check_image(image: Any, max_side: int | None = None) -> np.ndarray:
    """The image as a uint8 ``H x W x 3`` array, or a ``ValueError`` that names the problem and the fix."""
    if not isinstance(image, np.ndarray):
        raise ValueError(
            f"image must be a numpy uint8 array of shape (H, W, 3), got {type(image).__name__}; "
            "send it json_numpy-encoded (call json_numpy.patch() before requests.post, or use PolicyClient)"
        )
    if image.dtype != np.uint8:
        raise ValueError(f"image must have dtype uint8, got {image.dtype}; convert with image.astype(np.uint8) "
                         "(after scaling float images in [0, 1] by 255)")
    if image.ndim != 3:
        raise ValueError(f"image must have rank 3 (H, W, 3), got rank {image.ndim} with shape {tuple(image.shape)}")
    if image.shape[2] != 3:
        raise ValueError(f"image must have 3 channels (RGB), got {image.shape[2]} (shape {tuple(image.shape)}); "
                         "drop alpha with image[..., :3] or stack a grayscale image to 3 channels")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f"image is empty (shape {tuple(image.shape)}); send a non-empty H x W x 3 frame")
    if max_side is not None and max(image.shape[:2]) > max_side:
        raise ValueError(f"image of {image.shape[0]} x {image.shape[1]} exceeds the limit of {max_side} pixels a "
                         "side; resize it first (the model sees 224 x 224)")
    return image


def check_proprio(proprio: Any, dim: int) -> np.ndarray:
    """The robot state as a float ``(dim,)`` array, or a ``ValueError`` that says what was expected."""
    try:
        state = np.asarray(proprio, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"proprio must be {dim} numbers (the raw robot state), got {type(proprio).__name__}") from None
    if state.shape != (dim,):
        raise ValueError(f"proprio must have shape ({dim},) (the raw robot state this model was trained with), got "
                         f"shape {tuple(state.shape)}")
    if not np.isfinite(state).all():
        raise ValueError("proprio has NaN or infinite values; send the measured robot state")
    return state


def model_precision(model: torch.nn.Module) -> str:
    """``fp32`` / ``bf16`` / ``fp16`` / ``int8`` / ``int4``, or ``"<vision> vision + <llm> llm"`` when they differ."""
    parts = part_precisions(model)
    return parts["llm"] if parts["vision"] == parts["llm"] else f"{parts['vision']} vision + {parts['llm']} llm"


@dataclass
class _Request:
    image: np.ndarray
    instruction: str
    unnorm_key: str
    image_wrist: np.ndarray | None = None
    proprio: np.ndarray | None = None
    future: Future = field(default_factory=Future)


@dataclass
class _Call:
    """A function to run on the worker thread (the warm-up: compiled graphs and CUDA-graph trees are per thread)."""

    fn: Any
    future: Future = field(default_factory=Future)

    def run(self) -> None:
        if self.future.set_running_or_notify_cancel():
            try:
                self.future.set_result(self.fn())
            except BaseException as exc:  # noqa: BLE001 - goes back to the caller
                self.future.set_exception(exc)


class Policy:
    """One model + processor, safe to call from many threads; returns un-normalized actions.

    What the model needs to act comes from its checkpoint's policy settings (``model.policy_settings``:
    :mod:`prismatic.vla.policy_settings`), e.g. the centre crop of a model trained with image augmentation.
    ``center_crop`` / ``crop_area`` / ``execute_steps``, when given, override the checkpoint's, and each override
    is logged. ``max_batch_size`` bounds micro-batches (1 serializes requests one by one);
    ``max_queue`` bounds waiting requests (more raise :class:`PolicyBusyError`). ``compile`` runs the compiled
    decoder (``predict_action(compile=True)``); micro-batches are then padded to a power of two so that only
    :attr:`batch_buckets` sizes ever compile, and :meth:`warmup` compiles them all before the first request.
    """

    def __init__(
        self,
        model: Any,
        processor: Any,
        *,
        center_crop: bool | None = None,
        crop_area: float | None = None,
        execute_steps: int | None = None,
        max_batch_size: int = 8,
        max_queue: int = 256,
        name: str | None = None,
        compile: bool = False,
    ) -> None:
        if max_batch_size < 1:
            raise ValueError(f"max_batch_size must be >= 1, got {max_batch_size}")
        self.model = model
        self.processor = processor
        self.settings, overridden = model.policy_settings.override(
            center_crop=center_crop, crop_area=crop_area, execute_steps=execute_steps)
        for name, (was, now) in overridden.items():
            logger.info("policy setting %s: %r (the checkpoint's %r, overridden)", name, now, was)
        self.max_batch_size = max_batch_size
        self.compile = compile
        self.name = name or str(getattr(model.config, "_name_or_path", "") or type(model).__name__)
        self.precision = model_precision(model)
        self._queue: queue.Queue[_Request | _Call | None] = queue.Queue(maxsize=max_queue)
        self._model_lock = threading.Lock()
        self._start_lock = threading.Lock()
        self._worker: threading.Thread | None = None
        self._closed = False

    # === What the model offers ===
    @property
    def center_crop(self) -> bool:
        return self.settings.center_crop

    @property
    def execute_steps(self) -> int:
        """Actions of each chunk the checkpoint recommends executing open-loop before the next query."""
        return self.settings.execute_steps

    @property
    def unnorm_keys(self) -> list[str]:
        return sorted(self.model.norm_stats)

    @property
    def action_dims(self) -> dict[str, int]:
        return {key: self.model.get_action_dim(key) for key in self.unnorm_keys}

    @property
    def device(self) -> torch.device:
        return self.model.device

    def resolve_unnorm_key(self, unnorm_key: str | None) -> str:
        """The statistics key to use; a ``ValueError`` listing the valid keys when it is unknown or ambiguous."""
        return self.model.get_unnorm_key(unnorm_key)

    @property
    def action_chunk(self) -> int:
        """Actions per query (K); an ``/act`` reply is ``[K, D]`` when K > 1, ``(D,)`` as the release's otherwise."""
        return int(getattr(self.model.config, "action_chunk", 1))

    @property
    def num_images(self) -> int:
        return int(getattr(self.model.config, "num_images_in_input", 1) or 1)

    @property
    def proprio_dim(self) -> int:
        return int(getattr(self.model.config, "proprio_dim", 0) or 0)

    @property
    def inputs(self) -> dict[str, str]:
        """The ``/act`` fields this model needs, with what each must be."""
        fields = {"image": "uint8 H x W x 3 (the primary, third-person camera)", "instruction": "str"}
        if self.num_images > 1:
            fields["image_wrist"] = "uint8 H x W x 3 (the wrist camera)"
        if self.proprio_dim:
            fields["proprio"] = f"{self.proprio_dim} floats (the raw robot state; normalized by the server)"
        return fields

    def check_inputs(self, image_wrist: Any = None, proprio: Any = None) -> tuple[np.ndarray | None,
                                                                                   np.ndarray | None]:
        """The wrist image and state this model takes (validated), or a ``ValueError`` naming what is wrong."""
        if self.num_images > 1:
            if image_wrist is None:
                raise ValueError("this model sees a wrist camera too: send image_wrist (uint8 H x W x 3)")
            image_wrist = check_image(image_wrist)
        elif image_wrist is not None:
            raise ValueError("this model takes no wrist camera (num_images_in_input=1); drop image_wrist")
        if self.proprio_dim:
            if proprio is None:
                raise ValueError(f"this model needs the robot state: send proprio ({self.proprio_dim} floats)")
            proprio = check_proprio(proprio, self.proprio_dim)
        elif proprio is not None:
            raise ValueError("this model takes no robot state (proprio_dim=0); drop proprio")
        return image_wrist, proprio

    def metadata(self) -> dict[str, Any]:
        return {
            "inputs": self.inputs,
            "num_images_in_input": self.num_images,
            "proprio_dim": self.proprio_dim,
            "model": self.name,
            "unnorm_keys": self.unnorm_keys,
            "action_dim": self.action_dims,
            "action_chunk": self.action_chunk,
            "action_head": getattr(self.model.config, "action_head", "tokens"),
            "precision": self.precision,
            "compiled": self.compile,
            "device": str(self.device),
            "center_crop": self.center_crop,
            "execute_steps": self.execute_steps,
            "max_batch_size": self.max_batch_size,
            "policy_settings": self.settings.to_dict(),
        }

    # === Direct (synchronous) prediction ===
    def predict(
        self, images: Sequence[np.ndarray], instructions: Sequence[str], unnorm_key: str | None = None,
        wrist_images: Sequence[np.ndarray] | None = None, proprios: Sequence[np.ndarray] | None = None,
    ) -> np.ndarray:
        """Actions ``[B, action_dim]`` (``[B, K, action_dim]`` for a chunked model) for a batch, in the calling
        thread (serialized with the worker). ``wrist_images`` / ``proprios``: one per image, when the model takes
        them (:attr:`inputs`)."""
        if len(images) != len(instructions) or not images:
            raise ValueError(f"need as many images as instructions (at least one), got {len(images)} and "
                             f"{len(instructions)}")
        key = self.resolve_unnorm_key(unnorm_key)
        wrists = list(wrist_images) if wrist_images is not None else [None] * len(images)
        states = list(proprios) if proprios is not None else [None] * len(images)
        if len(wrists) != len(images) or len(states) != len(images):
            raise ValueError(f"need one wrist image and one proprio per image ({len(images)}), got {len(wrists)} "
                             f"and {len(states)}")
        extras = [self.check_inputs(w, s) for w, s in zip(wrists, states)]
        frames: list[Any] = [check_image(img) for img in images]
        if self.num_images > 1:
            frames = [[frame, wrist] for frame, (wrist, _) in zip(frames, extras)]
        state = np.stack([s for _, s in extras]) if self.proprio_dim else None
        prompts = [vla_prompt(text) for text in instructions]
        n = len(prompts)
        if self.compile:  # pad to a compiled batch size with copies of the last observation
            size = next(b for b in self.batch_buckets if b >= n) if n <= self.max_batch_size else n
            frames, prompts = frames + [frames[-1]] * (size - n), prompts + [prompts[-1]] * (size - n)
            state = None if state is None else np.concatenate([state, np.repeat(state[-1:], size - n, 0)])
        with self._model_lock:
            # the processor applies the settings' inference view (the centre crop), the one place that does
            inputs = self.processor(prompts, frames, policy_settings=self.settings).to(self.device)
            kwargs = {"proprio": state} if state is not None else {}
            if self.compile:
                kwargs["compile"] = True
            actions = self.model.predict_action(**inputs, unnorm_key=key, **kwargs)
        shape = (self.action_chunk, -1) if self.action_chunk > 1 else (-1,)
        return np.asarray(actions, dtype=np.float64).reshape(len(prompts), *shape)[:n]

    @property
    def batch_buckets(self) -> list[int]:
        """The batch sizes a compiled policy runs: powers of two below ``max_batch_size``, and it."""
        sizes = [1 << i for i in range(self.max_batch_size.bit_length()) if 1 << i < self.max_batch_size]
        return [*sizes, self.max_batch_size]

    def warmup(self, timeout: float | None = 600.0, in_worker: bool = True) -> float:
        """One prediction on a gray frame, so the first real request doesn't pay for lazy initialization (kernel
        selection, CUDA context, the thread pool); a compiled policy also compiles every batch bucket here. Returns
        its seconds.

        ``in_worker``: every bucket on the batching thread, where a server's requests run (the default: compiled
        graphs, CUDA-graph trees included, are recorded per thread, so a bucket warmed elsewhere would be recorded
        again by the first real request); ``False`` in the calling thread, for callers that only use
        :meth:`predict` (the evaluation harness), so that no second thread
        ever runs torch beside them: two threads' intra-op pools on a 2-core machine can starve each other.
        """
        start = time.perf_counter()
        gray = np.full((224, 224, 3), 128, np.uint8)
        wrist = gray if self.num_images > 1 else None
        state = np.zeros(self.proprio_dim) if self.proprio_dim else None

        def run_buckets() -> None:
            for size in self.batch_buckets if self.compile else [1]:
                self.predict([gray] * size, ["warm up"] * size, self.unnorm_keys[0],
                             None if wrist is None else [wrist] * size, None if state is None else [state] * size)

        if in_worker:  # every bucket on the thread that serves requests, so nothing is recorded again there
            call = _Call(run_buckets)
            self._ensure_worker()
            self._queue.put(call, timeout=timeout)
            call.future.result(timeout=timeout)
        else:
            run_buckets()
        return time.perf_counter() - start

    # === Queued (micro-batched) prediction ===
    def submit(self, image: np.ndarray, instruction: str, unnorm_key: str | None = None,
               image_wrist: np.ndarray | None = None, proprio: Any = None) -> Future:
        """Queue one observation; the future resolves to its action ``(action_dim,)``. Validates first."""
        if self._closed:
            raise RuntimeError("policy is closed")
        if not isinstance(instruction, str):
            raise ValueError(f"instruction must be a string, got {type(instruction).__name__}")
        wrist, state = self.check_inputs(image_wrist, proprio)
        request = _Request(check_image(image), instruction, self.resolve_unnorm_key(unnorm_key), wrist, state)
        self._ensure_worker()
        try:
            self._queue.put_nowait(request)
        except queue.Full:
            raise PolicyBusyError(f"{self._queue.maxsize} requests are already waiting; retry shortly") from None
        return request.future

    def act(self, image: np.ndarray, instruction: str, unnorm_key: str | None = None,
            timeout: float | None = None, image_wrist: np.ndarray | None = None, proprio: Any = None) -> np.ndarray:
        """The action for one observation (thread-safe; may share a batch with concurrent callers)."""
        return self.submit(image, instruction, unnorm_key, image_wrist, proprio).result(timeout=timeout)

    def close(self, timeout: float = 5.0) -> None:
        """Stop the worker after the requests already queued; anything left after it stops is cancelled."""
        self._closed = True
        if self._worker is not None and self._worker.is_alive():
            try:
                self._queue.put(None, timeout=timeout)
            except queue.Full:
                pass
            self._worker.join(timeout)
        while True:
            try:
                leftover = self._queue.get_nowait()
            except queue.Empty:
                break
            if leftover is not None:
                leftover.future.cancel()

    def _ensure_worker(self) -> None:
        with self._start_lock:
            if self._worker is None or not self._worker.is_alive():
                self._worker = threading.Thread(target=self._run, name="policy-worker", daemon=True)
                self._worker.start()

    def _run(self) -> None:
        while True:
            first = self._queue.get()
            if first is None:
                return
            if isinstance(first, _Call):
                first.run()
                continue
            batch, call = [first], None
            stop = False
            while len(batch) < self.max_batch_size:
                try:
                    nxt = self._queue.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    stop = True
                    break
                if isinstance(nxt, _Call):  # after the requests that came before it
                    call = nxt
                    break
                batch.append(nxt)
            # Cancelled futures (a client that went away) are dropped before any work is done for them.
            live = [r for r in batch if r.future.set_running_or_notify_cancel()]
            for key in dict.fromkeys(r.unnorm_key for r in live):
                self._serve_group([r for r in live if r.unnorm_key == key])
            if call is not None:
                call.run()
            if stop:
                return

    def _serve_group(self, group: list[_Request]) -> None:
        start = time.perf_counter()
        try:
            actions = self.predict([r.image for r in group], [r.instruction for r in group], group[0].unnorm_key,
                                   [r.image_wrist for r in group], [r.proprio for r in group])
            logger.debug("batch of %d in %.3f s", len(group), time.perf_counter() - start)
        except Exception as exc:  # noqa: BLE001 - every failure goes back to its caller
            if len(group) == 1:
                logger.exception("prediction failed")
                group[0].future.set_exception(exc)
                return
            # One bad request must not fail its batch-mates: retry them one by one.
            for request in group:
                self._serve_group([request])
            return
        for request, action in zip(group, actions):
            request.future.set_result(action)
