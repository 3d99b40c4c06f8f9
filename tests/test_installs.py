"""Installs that fit each user: the core install (the training library) works without the ``[sim]`` and ``[serve]``
extras, and the robot-side client runs as a lone file with only requests, json-numpy and numpy."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: a meta-path finder, run first in the subprocess, that makes the named top-level packages unimportable
BLOCKER = """
import importlib.abc, sys
class _Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r} (blocked by the test)", name=name)
        return None
sys.meta_path.insert(0, _Block())
"""
EXTRAS = {"fastapi", "uvicorn", "starlette", "metaworld", "mujoco", "gymnasium", "matplotlib", "imageio"}


def run(code: str, blocked: set[str], cwd: Path = ROOT) -> subprocess.CompletedProcess:
    program = f"BLOCKED = {sorted(blocked)!r}\n" + BLOCKER + textwrap.dedent(code)
    return subprocess.run([sys.executable, "-c", program], cwd=cwd, capture_output=True, text=True, timeout=600,
                          env={**__import__("os").environ, "OMP_NUM_THREADS": "1"})


def test_the_core_install_trains_and_exports_without_the_extras(tmp_path) -> None:
    proc = run(f"""
        import dataclasses
        from pathlib import Path
        from prismatic.conf.vla import VLAConfig
        from prismatic.training.train import TrainConfig, train
        from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets
        from prismatic.models.checkpoint import load_checkpoint
        from prismatic.serving import PolicyClient
        write_tiny_datasets(Path({str(tmp_path)!r}) / "data", episodes=2, steps=6, size=64, seed=0)
        vla = dataclasses.replace(VLAConfig.named("tiny+mx-tiny-bridge"), max_steps=1)
        run_dir = train(TrainConfig(vla=vla, data_root_dir=Path({str(tmp_path)!r}) / "data",
                        run_root_dir=Path({str(tmp_path)!r}), run_id="core", wandb=False, data_threads=1))
        load_checkpoint(run_dir / "hf")
        blocked = [m for m in BLOCKED if m in sys.modules]
        assert not blocked, blocked
        print("CORE-OK")
    """, EXTRAS)
    assert proc.returncode == 0 and "CORE-OK" in proc.stdout, proc.stderr[-4000:]


def test_missing_extras_name_the_install(tmp_path) -> None:
    proc = run("""
        for module, extra in (("prismatic.serving.app", "[serve]"), ("prismatic.eval.metaworld.env", "[sim]")):
            try:
                __import__(module)
            except ImportError as exc:
                assert extra in str(exc), exc
            else:
                raise AssertionError(module + " imported without its extra")
        print("ERRORS-OK")
    """, EXTRAS)
    assert proc.returncode == 0 and "ERRORS-OK" in proc.stdout, proc.stderr[-4000:]


def test_the_client_file_runs_alone_with_requests_json_numpy_and_numpy(tmp_path) -> None:
    (tmp_path / "client.py").write_text((ROOT / "prismatic/serving/client.py").read_text())
    proc = run("""
        from client import OpenLoopChunks, PolicyClient
        client = PolicyClient("http://127.0.0.1:9", timeout=1)
        loaded = sorted(m for m in ("torch", "transformers", "tensorflow", "prismatic") if m in sys.modules)
        assert not loaded, loaded
        print("CLIENT-OK")
    """, {"torch", "transformers", "tensorflow", "prismatic", "timm", "fastapi"}, cwd=tmp_path)
    assert proc.returncode == 0 and "CLIENT-OK" in proc.stdout, proc.stderr[-4000:]
