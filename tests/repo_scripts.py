"""Helpers for tests of the repository's command lines and servers: a script imported by its path, a free port on
the loopback interface.

Tests import the library (the scripts are thin command lines over it) or run a script as a subprocess.
"""

from __future__ import annotations

import importlib.util
import socket
from pathlib import Path
from types import ModuleType

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    """A TCP port on the loopback interface that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def load_script(relative: str) -> ModuleType:
    """The repository's script ``relative`` (e.g. ``"vla_scripts/quickstart.py"``) imported by its path, as a module
    named after the file (the script folders are not packages), so a test can call its functions or ``main(argv)``."""
    spec = importlib.util.spec_from_file_location(Path(relative).stem, REPO / relative)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
