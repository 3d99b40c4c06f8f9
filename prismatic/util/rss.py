"""Resident memory of this process: the one reader behind the benchmarks' and tests' memory numbers.

Linux's ``/proc/self/status`` is read directly (kB fields such as ``VmRSS``, ``VmHWM``, ``RssAnon``, ``RssFile``);
psutil covers other systems for the current and peak RSS. The kernel syncs the per-thread RSS counters behind
``VmHWM`` lazily, so the high-water mark can read a few pages below the current ``VmRSS``: :func:`peak_rss_bytes`
takes the larger of the two.
"""

from __future__ import annotations


def status_bytes(field: str) -> int:
    """One kB field of ``/proc/self/status`` in bytes (Linux; ``KeyError`` for a field it lacks)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    raise KeyError(f"/proc/self/status has no field {field!r}")


def rss_bytes(field: str = "VmRSS") -> int:
    """``VmRSS`` (now) or ``VmHWM`` (the kernel's high-water mark) of this process in bytes; psutil where there is
    no ``/proc`` (its ``peak_wset`` for the peak on Windows, else the current RSS)."""
    if field not in ("VmRSS", "VmHWM"):
        raise ValueError(f"field must be VmRSS or VmHWM, got {field!r}")
    try:
        return status_bytes(field)
    except OSError:
        pass
    import psutil

    info = psutil.Process().memory_info()
    return int(getattr(info, "peak_wset", info.rss)) if field == "VmHWM" else int(info.rss)


def peak_rss_bytes() -> int:
    """The peak RSS so far (since the last :func:`reset_peak_rss`), never below the current RSS."""
    return max(rss_bytes("VmHWM"), rss_bytes("VmRSS"))


def reset_peak_rss() -> bool:
    """Start a new peak: reset the kernel's RSS high-water mark to the current RSS (``clear_refs`` 5, Linux);
    whether it worked."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        return False
    return rss_bytes("VmHWM") <= rss_bytes("VmRSS") + (1 << 20)
