"""The malloc-arena cap: threads that allocate share two arenas instead of one each (glibc only)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                                reason="malloc arenas are glibc's")

# Sixteen threads allocate and hold memory at once, then glibc's own report (malloc_info) is counted: one <heap>
# element per arena.
PROBE = textwrap.dedent("""
    import ctypes, re, sys, tempfile, threading
    if sys.argv[1] == "cap":
        from prismatic.util.malloc import cap_malloc_arenas
        print("capped" if cap_malloc_arenas() else "not capped")
    elif sys.argv[1] == "pipeline":
        import prismatic.vla.datasets.pipeline.tf_setup  # noqa: F401  (caps before TensorFlow starts its threads)
    held, barrier = [], threading.Barrier(17)
    def work():
        held.append([bytearray(4096) for _ in range(256)])
        barrier.wait()
    threads = [threading.Thread(target=work) for _ in range(16)]
    for t in threads:
        t.start()
    barrier.wait()
    libc = ctypes.CDLL(None)
    libc.fopen.restype, libc.fopen.argtypes = ctypes.c_void_p, [ctypes.c_char_p, ctypes.c_char_p]
    libc.malloc_info.argtypes, libc.fclose.argtypes = [ctypes.c_int, ctypes.c_void_p], [ctypes.c_void_p]
    with tempfile.NamedTemporaryFile(suffix=".xml") as f:
        fp = libc.fopen(f.name.encode(), b"w")
        libc.malloc_info(0, fp)
        libc.fclose(fp)
        print("arenas", len(re.findall(r'<heap nr="[0-9]+">', open(f.name).read())))
    for t in threads:
        t.join()
""")


def _arenas(mode: str, **env: str) -> tuple[int, str]:
    environ = {k: v for k, v in os.environ.items() if k != "MALLOC_ARENA_MAX"} | env
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, env=environ, timeout=120,
                         check=True).stdout
    return int(out.split("arenas")[-1]), out


def test_threads_get_arenas_of_their_own_without_the_cap():
    n, _ = _arenas("none")
    assert n > 4  # the control: what the cap is for (glibc: one per thread, up to 8 per core)


def test_the_cap_keeps_two_arenas():
    n, out = _arenas("cap")
    assert "not capped" not in out and n <= 2


def test_the_data_pipeline_caps_its_process_before_tensorflow_starts():
    assert _arenas("pipeline")[0] <= 2


def test_malloc_arena_max_in_the_environment_wins():
    n, out = _arenas("cap", MALLOC_ARENA_MAX="0")  # glibc's default, as the user asked
    assert "not capped" in out and n > 4
