"""Micro-batches made on a background thread, so the GPU does not wait for the per-sample transforms (image
transforms, tokenizing), the collation and the copy into pinned memory between steps.

The thread reads ahead of the trainer, which moves the dataset's stream position (``state_dict()``,
``consumed()``) past the batches trained on. So each batch carries the dataset's state as of its own last sample,
and :meth:`BatchPrefetcher.consumed_position` puts the dataset at the state of the last batch handed out while a
checkpoint is saved: a resume then starts exactly after the batches that were trained on. The batches are the ones
the trainer's own thread would make, in the same order (nothing here draws random numbers).
"""

from __future__ import annotations

import queue
import threading
from contextlib import contextmanager
from typing import Any, Callable, Iterable, Iterator

_DONE = object()


class BatchPrefetcher:
    """Iterate ``batches()`` (a fresh iterable of micro-batches over ``dataset``) on a daemon thread, ``depth``
    batches ahead; ``pin`` pins each batch's tensors (for asynchronous copies to a GPU). With ``threaded=False``
    the caller's thread makes each batch when asked (no read-ahead; the same interface)."""

    def __init__(self, batches: Callable[[], Iterable[dict[str, Any]]], dataset: Any, depth: int = 2,
                 pin: bool = False, threaded: bool = True) -> None:
        self._batches, self._dataset, self._pin, self._threaded = batches, dataset, pin, threaded
        self._inline: Iterator[dict[str, Any]] | None = None
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._lock = threading.Lock()  # held while the thread advances the dataset, and while a save reads it
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._state: dict[str, Any] | None = None  # the dataset's state after the last batch handed out

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return self

    def __next__(self) -> dict[str, Any]:
        if not self._threaded:
            if self._inline is None:
                self._inline = iter(self._batches())
            batch = next(self._inline)
            return {k: v.pin_memory() if hasattr(v, "pin_memory") else v for k, v in batch.items()} if self._pin else batch
        if self._thread is None:  # started on first use: after a resume has positioned the dataset
            self._state = self._dataset.state_dict()
            self._thread = threading.Thread(target=self._produce, name="batch-prefetch", daemon=True)
            self._thread.start()
        item = self._queue.get()
        if item is _DONE:
            raise StopIteration
        if isinstance(item, BaseException):
            raise item
        batch, self._state = item
        return batch

    def _produce(self) -> None:
        try:
            iterator = iter(self._batches())
            while not self._stop.is_set():
                with self._lock:
                    batch = next(iterator, _DONE)
                    state = None if batch is _DONE else self._dataset.state_dict()
                if batch is _DONE:
                    self._put(_DONE)
                    return
                if self._pin:
                    batch = {k: v.pin_memory() if hasattr(v, "pin_memory") else v for k, v in batch.items()}
                self._put((batch, state))
        except BaseException as exc:  # noqa: BLE001 - handed to the trainer's thread, which raises it
            self._put(exc)

    def _put(self, item: Any) -> None:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    @contextmanager
    def consumed_position(self) -> Iterator[None]:
        """Inside the block the dataset reports (``state_dict()``, ``consumed()``) the stream as of the last batch
        handed out, and does not advance; afterwards it continues where the thread had read to."""
        if self._state is None or not self._threaded:
            yield
            return
        with self._lock:
            ahead = self._dataset.state_dict()
            self._dataset.load_state_dict(self._state)
            try:
                yield
            finally:
                self._dataset.load_state_dict(ahead)

    def close(self) -> None:
        """Stop the thread (it exits after the sample it is making)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
