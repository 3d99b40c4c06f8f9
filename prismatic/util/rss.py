"""Resident memory of this process: the one reader behind the benchmarks' and tests' memory numbers."""

from __future__ import annotations


def rss_bytes(field: str = "VmRSS") -> int:
    """``VmRSS`` (now) or ``VmHWM`` (the peak so far) of this process in bytes, from ``/proc/self/status``; psutil
    where there is no ``/proc`` (its ``peak_wset`` for the peak on Windows, else the current RSS)."""
    if field not in ("VmRSS", "VmHWM"):
        raise ValueError(f"field must be VmRSS or VmHWM, got {field!r}")
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    import psutil

    info = psutil.Process().memory_info()
    return int(getattr(info, "peak_wset", info.rss)) if field == "VmHWM" else int(info.rss)
