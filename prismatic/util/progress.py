"""Progress bars that stay readable in a log file: a live bar on a terminal, a status line now and then elsewhere.

tqdm redraws its bar with a carriage return at every refresh (10 a second by default). On a terminal that is one
line rewritten in place; in a file or a pipe (a cluster job's log, CI, ``| tee``) every redraw is kept, and bars of
nested loops or of other libraries interleave. tqdm has no newline mode (its printer always writes ``\\r``), so
:func:`progress_bar` returns

- a plain ``tqdm`` when the stream is a terminal (or a Jupyter kernel's stream), with the options it is given;
- otherwise a :class:`LineProgress`: the same tqdm object (same methods, counters and formatting), but it writes
  one newline-terminated line -- description, ``n/total``, elapsed and remaining time, rate, postfix -- when it
  starts, as it progresses at most once every ``interval`` seconds, and once more (overall rate) when it closes
  (the numbers are illustrative)::

      metaworld: 0/3000 (0%) [00:00<?, ?it/s]
      metaworld: 25/3000 (1%) [00:30<59:40,  0.83it/s, acc=0.031, loss=6.9012]
      ...
      metaworld: 3000/3000 (100%) [1:00:12<00:00,  0.83it/s, acc=0.914, loss=0.2107]

A new postfix or description alone writes no line; the next one shows it. ``interval`` defaults to
:data:`DEFAULT_INTERVAL_S`; the environment variable ``PRISMATIC_PROGRESS_INTERVAL`` (seconds) changes that default
for every bar of a run (the trainer's, the collector's, the evaluator's) without touching a command line.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from typing import Any, Iterable, Iterator, Optional, TextIO

from tqdm import tqdm

DEFAULT_INTERVAL_S = 30.0
INTERVAL_ENV = "PRISMATIC_PROGRESS_INTERVAL"


def default_interval() -> float:
    """Seconds between two status lines: ``$PRISMATIC_PROGRESS_INTERVAL`` when set, else 30."""
    value = os.environ.get(INTERVAL_ENV)
    if not value:
        return DEFAULT_INTERVAL_S
    try:
        seconds = float(value)
    except ValueError:
        raise ValueError(f"{INTERVAL_ENV}={value!r} is not a number of seconds") from None
    if not seconds >= 0:
        raise ValueError(f"{INTERVAL_ENV}={value!r} must be >= 0 seconds")
    return seconds


def is_interactive(stream: Optional[TextIO] = None) -> bool:
    """Whether ``stream`` (default ``sys.stderr``) redraws a carriage-returned line in place: a terminal, or the
    stream of a Jupyter kernel (whose front end renders ``\\r`` too)."""
    stream = sys.stderr if stream is None else stream
    if stream is None:  # pythonw, or stderr closed
        return False
    if type(stream).__module__.split(".")[0] == "ipykernel":
        return True
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


class LineProgress(tqdm):
    """A tqdm bar for logs: newline-terminated status lines, the first at start, then at most one per ``interval``
    seconds however often it is updated or its postfix set, and a last one (overall rate) at :meth:`close`.

    Lines are written from the caller's thread only (``miniters=1`` keeps tqdm's monitor thread idle), so a line
    is never cut by another write of the same process."""

    def __init__(self, *args: Any, interval: Optional[float] = None, **kwargs: Any) -> None:
        self.interval = default_interval() if interval is None else float(interval)
        self._last_line_t = -math.inf
        kwargs.setdefault("mininterval", self.interval)  # tqdm's own update() then skips the clock between lines
        kwargs["miniters"] = 1  # a fixed count: no dynamic miniters, so tqdm's monitor thread never redraws
        if kwargs.get("bar_format") is None:
            kwargs["bar_format"] = self._line_format(kwargs.get("desc"), kwargs.get("total"), args)
        super().__init__(*args, **kwargs)

    @staticmethod
    def _line_format(desc: Optional[str], total: Any, args: tuple) -> str:
        known = total is not None or (args and hasattr(args[0], "__len__"))
        counts = "{n_fmt}/{total_fmt} ({percentage:.0f}%) [{elapsed}<{remaining}, " if known else "{n_fmt} [{elapsed}, "
        return ("{desc}: " if desc else "") + counts + "{rate_fmt}{postfix}]"

    def set_postfix(self, ordered_dict: Any = None, refresh: bool = True, **kwargs: Any) -> None:
        """As tqdm's, but a new postfix alone writes no line: the next line (progress, or the end) shows it."""
        super().set_postfix(ordered_dict, refresh=False, **kwargs)

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        super().set_postfix_str(s, refresh=False)

    def set_description(self, desc: Optional[str] = None, refresh: bool = True) -> None:
        super().set_description(desc, refresh=False)

    def display(self, msg: Optional[str] = None, pos: Optional[int] = None) -> bool:
        """Write the status line when ``interval`` has passed since the last one; ``msg`` (tqdm's way of erasing
        a bar: ``''``) has nothing to erase in a log and writes nothing."""
        if msg is not None:
            return False
        if self.total and self.n >= self.total:  # finished: close() writes the last line, with the overall rate
            return False
        now = self._time()
        if now - self._last_line_t < self.interval:
            return False
        self._write_line(now)
        return True

    def _write_line(self, now: float) -> None:
        self._last_line_t = now
        self.fp.write(self.__str__() + "\n")
        flush = getattr(self.fp, "flush", None)
        if flush is not None:
            flush()

    def close(self) -> None:
        if self.disable:
            return
        with self._lock:
            self._ema_dt = lambda: None  # the final line gives the overall rate, as tqdm's own close does
            self._write_line(self._time())
        self.leave = False  # tqdm's close then only "erases" the bar, which display() ignores
        super().close()


def progress_bar(iterable: Optional[Iterable] = None, *, interval: Optional[float] = None,
                 file: Optional[TextIO] = None, **tqdm_kwargs: Any) -> tqdm:
    """A tqdm bar (``tqdm(iterable, **tqdm_kwargs)``) on a terminal, a :class:`LineProgress` writing a status
    line at most every ``interval`` seconds (default :func:`default_interval`) when ``file`` (default stderr) is
    a file or a pipe. Use it as tqdm: ``update``, ``set_postfix``, ``close``, ``with``, iteration."""
    stream = sys.stderr if file is None else file
    if is_interactive(stream):
        return tqdm(iterable, file=file, **tqdm_kwargs)
    return LineProgress(iterable, file=file, interval=interval, **tqdm_kwargs)


@contextlib.contextmanager
def transformers_bars_on_a_terminal_only() -> Iterator[None]:
    """transformers' own bars ("Loading weights", "Writing model shards") off for the block when stderr is not a
    terminal, then back as they were: they cannot write status lines, only carriage-returned redraws."""
    from transformers.utils import logging as hf_logging

    turn_off = hf_logging.is_progress_bar_enabled() and not is_interactive()
    if turn_off:
        hf_logging.disable_progress_bar()
    try:
        yield
    finally:
        if turn_off:
            hf_logging.enable_progress_bar()


__all__ = ["DEFAULT_INTERVAL_S", "INTERVAL_ENV", "LineProgress", "default_interval", "is_interactive",
           "progress_bar", "transformers_bars_on_a_terminal_only"]
