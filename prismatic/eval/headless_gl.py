"""MuJoCo's offscreen OpenGL backend (``MUJOCO_GL``) for the simulators' harnesses, chosen once per process.

A backend the user set is kept. Otherwise EGL, then OSMesa, is tried in a subprocess (PyOpenGL fixes its platform
at first import, so a failed attempt in this process could not be undone); the choice is written to ``os.environ``,
so later calls and child processes skip the probe. Must run before PyOpenGL is imported.
"""

from __future__ import annotations

import os
import subprocess
import sys

#: opens and frees an 8 x 8 context with the backend named by ``{0}``
GL_PROBE = "from mujoco.{0} import GLContext; c = GLContext(8, 8); c.make_current(); c.free()"
BACKENDS = ("egl", "osmesa")


def select_gl_backend(help_text: str, error: type[Exception] = RuntimeError) -> str:
    """The backend in use (``MUJOCO_GL``), probed and set when unset; ``error(help_text + what each backend said)``
    when none opens a context."""
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        return chosen
    errors = []
    for backend in BACKENDS:
        env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
        probe = subprocess.run([sys.executable, "-c", GL_PROBE.format(backend)], env=env, capture_output=True,
                               text=True, timeout=120)
        if probe.returncode == 0:
            os.environ["MUJOCO_GL"] = os.environ["PYOPENGL_PLATFORM"] = backend
            return backend
        lines = probe.stderr.strip().splitlines()
        errors.append(f"{backend}: {lines[-1] if lines else f'exit code {probe.returncode}'}")
    raise error(f"{help_text} Errors: {'; '.join(errors)}")
