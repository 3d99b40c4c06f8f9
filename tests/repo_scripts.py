"""Helpers for tests of the repository's command lines: find a free port; import a script file as a module.

Tests import the library (the scripts are thin command lines over it) or run a script as a subprocess;
``load_script`` stays only until ``tests/vla_scripts/test_train.py`` no longer needs it.
"""

from __future__ import annotations

import importlib.util
import socket
import sys
from pathlib import Path
from types import ModuleType

REPO = Path(__file__).resolve().parents[1]


def load_script(relative_path: str, module_name: str | None = None) -> ModuleType:
    """Import ``REPO/relative_path`` (e.g. ``"scripts/make_tiny_rlds.py"``) as a module, once per name.

    The module goes into ``sys.modules`` before it runs: dataclasses resolve string annotations through it.
    """
    name = module_name or Path(relative_path).stem
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, REPO / relative_path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def free_port() -> int:
    """A TCP port on the loopback interface that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]
