"""A package of the repository's ``scripts/`` folder (``scripts/metaworld_experiments``) imported as
``python scripts/x.py`` sees it, a top-level package beside the script, without adding ``scripts/`` to ``sys.path``."""

from __future__ import annotations

import importlib
import importlib.util
import sys
from types import ModuleType

from repo_scripts import REPO


def load_script_package(name: str) -> ModuleType:
    """``scripts/<name>/`` as the top-level package ``name`` (registered in ``sys.modules``, so its modules import
    each other, and a script loaded afterwards by its path finds it)."""
    if name in sys.modules:
        return sys.modules[name]
    folder = REPO / "scripts" / name
    spec = importlib.util.spec_from_file_location(name, folder / "__init__.py",
                                                  submodule_search_locations=[str(folder)])
    package = importlib.util.module_from_spec(spec)
    sys.modules[name] = package
    spec.loader.exec_module(package)
    return package


def load_script_module(package: str, module: str) -> ModuleType:
    """``scripts/<package>/<module>.py`` as ``package.module``."""
    load_script_package(package)
    return importlib.import_module(f"{package}.{module}")
