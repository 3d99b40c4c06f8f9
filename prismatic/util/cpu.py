"""What this machine's CPU can do fast: its ``/proc/cpuinfo`` flags and model name, and whether it has the matrix
units that make bf16 (AVX512-BF16, AMX) and int8 (VNNI, AMX-INT8) products fast.

It sits below the model (``prismatic.models.precision`` and ``prismatic.models.w8a8`` both ask it), so the two
need not import each other.
"""

from __future__ import annotations

import functools
from pathlib import Path


@functools.cache  # the CPU does not change under a running process; loading a model asks once per part
def _cpuinfo(key: str) -> str:
    """The value of ``key`` in the first processor's ``/proc/cpuinfo`` entry ("" where there is none)."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return ""
    line = next((ln for ln in lines if ln.startswith(key)), "")
    return line.partition(":")[2].strip()


def cpu_flags() -> set[str]:
    """The CPU's feature flags (``avx512_vnni``, ``amx_bf16``, ...); empty where /proc/cpuinfo is not there."""
    return set(_cpuinfo("flags").split())


def cpu_model_name() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` (``platform.processor()`` elsewhere)."""
    import platform

    return _cpuinfo("model name") or platform.processor() or platform.machine()


def cpu_int8_report() -> tuple[bool, str]:
    """Whether this CPU has int8 dot-product units (what makes ``w8a8`` fast), and one line that says so."""
    flags = cpu_flags()
    units = [name for flag, name in (("amx_int8", "AMX-INT8"), ("avx512_vnni", "AVX512-VNNI"), ("avx_vnni", "AVX-VNNI"))
             if flag in flags]
    if units:
        return True, f"int8 on this CPU: fast ({' and '.join(units)})"
    return False, "int8 on this CPU: no VNNI or AMX units, so w8a8 will gain little over fp32"


def cpu_bf16_report() -> tuple[bool, str]:
    """Whether this CPU multiplies bf16 matrices in hardware, and one line that says so."""
    flags = cpu_flags()
    units = [name for flag, name in (("amx_bf16", "AMX"), ("avx512_bf16", "AVX512-BF16")) if flag in flags]
    if units:
        return True, f"bf16 on this CPU: fast ({' and '.join(units)})"
    return False, ("bf16 on this CPU: slow (no AVX512-BF16 or AMX units, so bf16 matmuls are emulated and usually "
                   "slower than fp32); use fp32 here, or bf16 on a GPU")
