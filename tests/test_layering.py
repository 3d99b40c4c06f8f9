"""The layers point one way: no folder of ``prismatic/`` imports a folder that imports it back, the model knows
nothing of training, data or HTTP, and nothing in the library imports the command-line folders."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "prismatic"


def _imports(path: Path) -> set[str]:
    """Every module named by an import anywhere in ``path`` (function-level imports included); ``from a.b import
    c`` names both ``a.b`` and ``a.b.c`` (which may be a submodule)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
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


# --- the module graph: every import of prismatic/ resolved to the module it loads -----------------------------------

#: Import cycles between modules of ``prismatic/`` known today and not yet broken, each as the sorted list of the
#: modules of one strongly connected component. Empty: a new cycle fails the test; fix it rather than listing it.
KNOWN_MODULE_CYCLES: list[list[str]] = []


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _runtime_import_nodes(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    """The imports that run: top-level and function-level ones, not those under ``if TYPE_CHECKING:`` (annotations
    only, never executed)."""
    found: list[ast.Import | ast.ImportFrom] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            found.append(node)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def module_graph() -> dict[str, set[str]]:
    """``{module: modules of prismatic/ it imports}``; ``from a.b import c`` counts as ``a.b.c`` when that is a
    module, else ``a.b``; relative imports are resolved against the importing module."""
    paths = {_module_name(p): p for p in PKG.rglob("*.py")}

    def resolve(name: str) -> str | None:
        while name and name not in paths:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for module, path in paths.items():
        package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
        deps: set[str] = set()
        for node in _runtime_import_nodes(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                deps.update(r for a in node.names if (r := resolve(a.name)))
                continue
            base = (".".join(package[:len(package) - node.level + 1] + [node.module or ""]).rstrip(".")
                    if node.level else node.module or "")
            if base.split(".")[0] == "prismatic":
                deps.update(r for a in node.names if (r := resolve(f"{base}.{a.name}")))
        graph[module] = deps - {module}
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm, iteratively), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    cycles.append(sorted(component))
    return sorted(cycles)


def test_the_cycle_finder_finds_a_loop() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert import_cycles(graph) == [["a", "b", "c"]]
    assert "prismatic.util.cpu" in module_graph()["prismatic.models.w8a8"]  # function-level imports count too


def test_no_import_cycle_between_modules() -> None:
    """No module of prismatic/ imports, directly or through others, a module that imports it back (issue 36: the
    folder check above cannot see a loop inside one folder, as models/precision.py <-> w8a8.py was)."""
    assert import_cycles(module_graph()) == KNOWN_MODULE_CYCLES


def test_evaluation_imports_nothing_of_the_benchmarks() -> None:
    """``eval`` sits beside ``bench``, not below it: measurement helpers both need live below both."""
    graph = module_graph()
    wrong = {m: sorted(d for d in deps if d.startswith("prismatic.bench"))
             for m, deps in graph.items() if m.startswith("prismatic.eval")}
    assert not {m: d for m, d in wrong.items() if d}


def _script_paths(tree: ast.AST) -> list[str]:
    """String constants (docstrings aside) that name a file or the folder of ``vla_scripts/`` or ``scripts/``, as a
    path to run would: ``"vla_scripts/train.py"``, ``ROOT / "scripts" / "x.py"``. Prose that mentions a script
    (``"export one with scripts/export_hf.py"``) has spaces and is not a path."""
    docstrings = {id(node.body[0].value) for node in ast.walk(tree)
                  if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                  and node.body and isinstance(node.body[0], ast.Expr) and isinstance(node.body[0].value, ast.Constant)}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings:
            text = node.value.strip()
            parts = text.split("/")
            if text in ("scripts", "vla_scripts") or (" " not in text and text.endswith(".py")
                                                      and {"scripts", "vla_scripts"} & set(parts[:-1])):
                found.append(text)
    return found


def test_the_script_path_check_sees_a_script_run_by_its_path() -> None:
    code = ('"""Runs vla_scripts/train.py."""\nimport subprocess, sys\n'
            'subprocess.run([sys.executable, str(ROOT / "vla_scripts/train.py")])\n'
            'subprocess.run([sys.executable, ROOT / "scripts" / "export_hf.py"])\n'
            'raise SystemExit("export it with scripts/export_hf.py")\n')
    assert _script_paths(ast.parse(code)) == ["vla_scripts/train.py", "scripts"]


def test_library_runs_no_command_line_file_by_its_path() -> None:
    """Nothing in prismatic/ names a file of vla_scripts/ or scripts/ to run (it calls the library, or starts a
    module entry point with ``python -m``); imports of those folders are checked above."""
    found = {str(p.relative_to(PKG.parent)): paths for p in PKG.rglob("*.py")
             if (paths := _script_paths(ast.parse(p.read_text())))}
    assert not found


DATA_FORMATS = ("rlds", "lerobot")
DATASETS = PKG / "vla" / "datasets"


def _names_a_format(module: str, formats: tuple[str, ...]) -> bool:
    return any(module == f"prismatic.vla.datasets.{f}" or module.startswith(f"prismatic.vla.datasets.{f}.")
               for f in formats)


def test_no_data_format_imports_another_format() -> None:
    for fmt in DATA_FORMATS:
        others = tuple(o for o in DATA_FORMATS if o != fmt)
        for path in sorted((DATASETS / fmt).rglob("*.py")):
            bad = sorted(m for m in _imports(path) if _names_a_format(m, others))
            assert not bad, f"{path.relative_to(PKG)} imports {bad}: what needs two formats lives above them"


def test_the_data_pipeline_imports_no_format() -> None:
    """The format-agnostic pipeline reaches the formats only through ``pipeline/formats.py``'s table of openers."""
    for path in sorted((DATASETS / "pipeline").rglob("*.py")):
        bad = sorted(m for m in _imports(path) if _names_a_format(m, DATA_FORMATS))
        assert not bad, f"{path.relative_to(PKG)} imports {bad}"
