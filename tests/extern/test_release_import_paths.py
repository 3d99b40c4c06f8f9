"""Code written against the released OpenVLA (and its forks) imports the model from ``prismatic.extern.hf`` and
the prompt builders from ``prismatic.models.backbones.llm.prompting``; those paths keep working and give the very
classes of :mod:`prismatic.models` (one implementation, no copies)."""

from __future__ import annotations

import importlib

import pytest

import prismatic.models as models
import prismatic.vla.prompting as prompting


@pytest.mark.parametrize(
    ("module", "names"),
    [
        ("prismatic.extern.hf", ["OpenVLAConfig", "OpenVLAForActionPrediction", "PrismaticConfig",
                                 "PrismaticForConditionalGeneration", "PrismaticImageProcessor", "PrismaticProcessor"]),
        ("prismatic.extern.hf.configuration_prismatic", ["OpenVLAConfig", "PrismaticConfig"]),
        ("prismatic.extern.hf.modeling_prismatic", ["OpenVLAForActionPrediction", "PrismaticForConditionalGeneration",
                                                    "PrismaticPreTrainedModel"]),
        ("prismatic.extern.hf.processing_prismatic", ["PrismaticImageProcessor", "PrismaticProcessor"]),
    ],
)
def test_released_model_paths_reexport_the_one_implementation(module: str, names: list[str]) -> None:
    mod = importlib.import_module(module)
    for name in names:
        assert getattr(mod, name) is getattr(models, name), f"{module}.{name} is not prismatic.models.{name}"


def test_released_prompting_path_reexports_the_prompt_builders() -> None:
    old = importlib.import_module("prismatic.models.backbones.llm.prompting")
    assert old.PurePromptBuilder is prompting.PurePromptBuilder
    assert old.vla_prompt("Pick up the Carrot") == "In: What action should the robot take to pick up the carrot?\nOut:"


def test_shims_hold_no_logic() -> None:
    """The shims only import and re-export: no function or class is defined in them."""
    import ast
    from pathlib import Path

    root = Path(models.__file__).resolve().parents[1] / "extern" / "hf"
    for path in root.glob("*.py"):
        tree = ast.parse(path.read_text())
        defined = [n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef, ast.AsyncFunctionDef))]
        assert not defined, f"{path} defines {[n.name for n in defined]}: the model's logic belongs in prismatic.models"
