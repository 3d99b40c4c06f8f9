"""The layers point one way: no folder of ``prismatic/`` imports a folder that imports it back, the model knows
nothing of training, data or HTTP, and nothing in the library imports the command-line folders."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "prismatic"


def _imports(path: Path) -> set[str]:
    """Every module named by an import anywhere in ``path`` (function-level imports included)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _layer(module: str) -> str | None:
    """``prismatic.vla.datasets.rlds`` -> ``vla.datasets``; ``prismatic.models.x`` -> ``models``."""
    parts = module.split(".")
    if parts[0] != "prismatic" or len(parts) < 2:
        return None
    if parts[1] == "vla" and len(parts) > 2 and parts[2] == "datasets":
        return "vla.datasets"
    return parts[1]


def _folder_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for path in PKG.rglob("*.py"):
        own = _layer("prismatic." + ".".join(path.relative_to(PKG).with_suffix("").parts))
        if own is None or own == "__init__":
            continue
        deps = {_layer(m) for m in _imports(path)} - {None, own, "__init__"}
        graph.setdefault(own, set()).update(d for d in deps if d)  # type: ignore[misc]
    return graph


def test_no_folder_imports_one_that_imports_it_back() -> None:
    graph = _folder_graph()

    def reaches(src: str, dst: str, seen: set[str]) -> bool:
        return any(n == dst or (n not in seen and reaches(n, dst, seen | {n})) for n in graph.get(src, ()))

    cycles = sorted(f"{a} <-> {b}" for a in graph for b in graph[a] if reaches(b, a, {b}))
    assert not cycles, f"import cycles between folders: {cycles}"


def test_the_model_knows_nothing_of_training_data_or_http() -> None:
    forbidden = {"training", "vla.datasets", "serving", "eval"}
    assert not graph_deps("models") & forbidden, graph_deps("models")
    assert not graph_deps("vla") & {"models", *forbidden}, graph_deps("vla")


def graph_deps(layer: str) -> set[str]:
    return _folder_graph().get(layer, set())


def test_library_imports_no_command_line_folder() -> None:
    for path in PKG.rglob("*.py"):
        assert not {m for m in _imports(path) if m.split(".")[0] in ("vla_scripts", "scripts")}, path


def test_serving_and_the_model_import_no_tensorflow() -> None:
    code = ("import sys; import prismatic.serving.app, prismatic.serving.deploy, prismatic.serving.policy, "
            "prismatic.models; "
            "bad = [m for m in ('tensorflow', 'tensorflow_datasets') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=PKG.parent)
