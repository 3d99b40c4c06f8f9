"""The policy server for ``quickstart --serve``: the deploy command line (:func:`prismatic.serving.deploy.main`) on a
trained checkpoint, in a process of its own on a free loopback port, waited on until ``/health`` answers.

It runs as ``python -m prismatic.eval.metaworld.policy_server <deploy flags>`` (this module's entry point, the
command line of ``vla_scripts/deploy.py``), so the library never starts a script by its path.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

#: How this process starts the server: ``python -m`` this module.
SERVER_COMMAND = (sys.executable, "-m", "prismatic.eval.metaworld.policy_server")
#: Seconds the server gets to load the checkpoint and answer ``/health``.
STARTUP_TIMEOUT_S = 300


def free_port() -> int:
    """A TCP port on the loopback interface that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(checkpoint: Path) -> tuple[subprocess.Popen, str]:
    """The server on ``checkpoint``, which brings its own policy settings (crop, chunk, execute steps); returns the
    process and its URL once it answers, or raises (and kills it) if it exits or stays silent."""
    port = free_port()
    proc = subprocess.Popen([*SERVER_COMMAND, "--openvla_path", str(checkpoint), "--port", str(port)])
    url = f"http://127.0.0.1:{port}"
    from prismatic.serving.client import PolicyClient

    deadline = time.time() + STARTUP_TIMEOUT_S
    with PolicyClient(url, timeout=5) as client:
        while time.time() < deadline:
            if proc.poll() is not None:
                raise RuntimeError(f"the policy server exited with code {proc.returncode}")
            try:
                client.health()
                return proc, url
            except Exception:  # not up yet
                time.sleep(1)
    proc.kill()
    raise TimeoutError(f"the policy server at {url} did not come up within {STARTUP_TIMEOUT_S} s")


if __name__ == "__main__":
    from prismatic.serving.deploy import main

    main()
