"""Progress bars: a tqdm bar on a terminal; in a file or a pipe, a few newline-terminated status lines."""

from __future__ import annotations

import io
import sys
import time

import pytest
from tqdm import tqdm

from prismatic.util.progress import (
    INTERVAL_ENV,
    LineProgress,
    default_interval,
    progress_bar,
    transformers_bars_on_a_terminal_only,
)


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_in_a_file_the_lines_are_bounded_by_time_not_by_updates() -> None:
    out, interval, total = io.StringIO(), 0.05, 50_000
    start = time.perf_counter()
    bar = progress_bar(total=total, desc="train", file=out, interval=interval)
    assert isinstance(bar, LineProgress)
    for i in range(total):  # every update sets the postfix too, as the training loop does
        bar.set_postfix(loss=f"{1 / (i + 1):.4f}", acc="0.500")
        bar.update(1)
        if i % 5_000 == 0:
            time.sleep(interval)  # long enough for a periodic line, however fast the machine
    bar.close()
    elapsed = time.perf_counter() - start

    text = out.getvalue()
    lines = text.splitlines()
    assert "\r" not in text and text.endswith("\n")
    assert 2 <= len(lines) <= elapsed / interval + 2, (len(lines), elapsed)
    assert lines[0].startswith(f"train: 0/{total} (0%)")
    assert lines[-1].startswith(f"train: {total}/{total} (100%)") and "acc=0.500, loss=0.0000]" in lines[-1]
    assert sum(line.startswith(f"train: {total}/") for line in lines) == 1  # reaching the total: close() says it
    assert len(lines) > 2  # the periodic lines do come (the loop slept past the interval ten times)


def test_an_iterable_of_unknown_length_gets_a_first_and_a_last_line() -> None:
    out = io.StringIO()
    assert list(progress_bar(iter(range(1000)), desc="writing x train", unit="episode", file=out, interval=3600)) \
        == list(range(1000))
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and lines[-1].startswith("writing x train: 1000 [") and "episode/s" in lines[-1]


def test_a_disabled_bar_and_a_closed_one_write_nothing_more() -> None:
    out = io.StringIO()
    bar = progress_bar(total=3, file=out, disable=True)
    bar.update(3)
    bar.close()
    assert out.getvalue() == ""
    with progress_bar(total=3, file=out, interval=3600) as bar:
        bar.update(1)
    written = out.getvalue()
    bar.close()
    bar.set_postfix_str("after")
    assert out.getvalue() == written and len(written.splitlines()) == 2


def test_a_new_postfix_alone_writes_no_line() -> None:
    out = io.StringIO()
    bar = progress_bar(total=10, desc="evaluating", file=out, interval=0)
    for i in range(100):
        bar.set_postfix_str(f"task {i}")
        bar.set_postfix(loss=i)
    assert len(out.getvalue().splitlines()) == 1  # the first line only
    bar.update(1)
    assert out.getvalue().splitlines()[-1].startswith("evaluating: 1/10") and "loss=99" in out.getvalue()


def test_a_terminal_gets_tqdm_itself() -> None:
    term = _Terminal()
    bar = progress_bar(total=3, desc="train", file=term)
    assert type(bar) is tqdm
    bar.update(3)
    bar.close()
    assert "\r" in term.getvalue()


def test_the_interval_comes_from_the_environment(monkeypatch) -> None:
    monkeypatch.delenv(INTERVAL_ENV, raising=False)
    assert default_interval() == 30.0 and progress_bar(total=1, file=io.StringIO()).interval == 30.0
    monkeypatch.setenv(INTERVAL_ENV, "0")
    out = io.StringIO()
    with progress_bar(total=5, file=out) as bar:
        for _ in range(4):
            bar.update(1)
    assert len(out.getvalue().splitlines()) == 6  # the start, each of the 4 updates (none reaches 5), the end
    monkeypatch.setenv(INTERVAL_ENV, "soon")
    with pytest.raises(ValueError, match="PRISMATIC_PROGRESS_INTERVAL"):
        default_interval()


def test_transformers_bars_are_off_only_while_stderr_is_not_a_terminal(monkeypatch) -> None:
    from transformers.utils import logging as hf_logging

    assert hf_logging.is_progress_bar_enabled()
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    with transformers_bars_on_a_terminal_only():
        assert not hf_logging.is_progress_bar_enabled()
    assert hf_logging.is_progress_bar_enabled()
    monkeypatch.setattr(sys, "stderr", _Terminal())
    with transformers_bars_on_a_terminal_only():
        assert hf_logging.is_progress_bar_enabled()
