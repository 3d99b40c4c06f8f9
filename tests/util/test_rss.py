"""The process memory reader behind the benchmarks' and tests' memory numbers."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from prismatic.util.rss import peak_rss_bytes, reset_peak_rss, rss_bytes, status_bytes


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
def test_rss_sees_touched_memory_and_the_peak_holds_it() -> None:
    before = rss_bytes()
    block = np.ones(64 << 20, dtype=np.uint8)  # 64 MiB, every page written
    grown = rss_bytes() - before
    assert 56 << 20 < grown < 96 << 20, grown
    del block
    assert rss_bytes("VmHWM") >= before + (56 << 20)
    assert reset_peak_rss()  # the peak starts again from the current RSS
    assert peak_rss_bytes() >= rss_bytes() and peak_rss_bytes() < before + (32 << 20)
    assert status_bytes("RssAnon") + status_bytes("RssFile") <= rss_bytes() + (1 << 20)
    with pytest.raises(KeyError, match="no field"):
        status_bytes("NoSuchField")


def test_unknown_field_is_refused() -> None:
    with pytest.raises(ValueError, match="VmRSS or VmHWM"):
        rss_bytes("VmSize")
