"""``oxe.registry``: registering datasets and mixtures, lookup errors, user dataset modules."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from prismatic.vla.datasets.oxe import registry
from prismatic.vla.datasets.oxe.registry import (
    ActionEncoding,
    StateEncoding,
    get_dataset_config,
    get_mixture,
    import_dataset_module,
    register_dataset,
    register_mixture,
)

CONFIG = {
    "image_obs_keys": {"primary": "image"},
    "state_obs_keys": ["state"],
    "state_encoding": StateEncoding.POS_EULER,
    "action_encoding": ActionEncoding.EEF_POS,
}


def identity(traj: dict) -> dict:
    return traj


@pytest.fixture(autouse=True)
def restore_registry() -> Iterator[None]:
    """Undo whatever a test registers, so the built-in registry stays as imported."""
    tables = (registry.OXE_DATASET_CONFIGS, registry.OXE_STANDARDIZATION_TRANSFORMS, registry.OXE_NAMED_MIXTURES)
    saved = [dict(table) for table in tables]
    yield
    for table, copy in zip(tables, saved, strict=True):
        table.clear()
        table.update(copy)


def test_register_fills_defaults_and_is_found() -> None:
    register_dataset("my_robot", CONFIG, identity)
    config = get_dataset_config("my_robot")
    assert config["image_obs_keys"] == {"primary": "image", "secondary": None, "wrist": None}
    assert config["depth_obs_keys"] == {"primary": None, "secondary": None, "wrist": None}
    assert registry.OXE_STANDARDIZATION_TRANSFORMS["my_robot"] is identity
    assert get_mixture("my_robot") == [("my_robot", 1.0)]


def test_duplicate_registration_needs_overwrite() -> None:
    register_dataset("my_robot", CONFIG, identity)
    with pytest.raises(ValueError, match="already registered"):
        register_dataset("my_robot", CONFIG, identity)
    with pytest.raises(ValueError, match="already registered"):
        register_dataset("bridge_orig", CONFIG, identity)  # built-ins are protected the same way
    register_dataset("my_robot", {**CONFIG, "state_obs_keys": [None]}, identity, overwrite=True)
    assert get_dataset_config("my_robot")["state_obs_keys"] == [None]


def test_bad_configs_are_rejected() -> None:
    with pytest.raises(ValueError, match="lacks"):
        register_dataset("bad", {"image_obs_keys": {}}, identity)
    with pytest.raises(ValueError, match="unknown cameras"):
        register_dataset("bad", {**CONFIG, "image_obs_keys": {"left": "image"}}, identity)
    with pytest.raises(TypeError, match="callable"):
        register_dataset("bad", CONFIG, "not a function")  # type: ignore[arg-type]


def test_mixture_registration_and_errors() -> None:
    register_mixture("my_mix", [("bridge_orig", 2), ("kuka", 1)])
    assert get_mixture("my_mix") == [("bridge_orig", 2.0), ("kuka", 1.0)]
    with pytest.raises(ValueError, match="already registered"):
        register_mixture("my_mix", [("kuka", 1.0)])
    with pytest.raises(ValueError, match="non-negative"):
        register_mixture("negative", [("kuka", -1.0)])
    with pytest.raises(ValueError, match="at least one"):
        register_mixture("empty", [])


def test_unknown_mixture_lists_the_known_ones() -> None:
    with pytest.raises(ValueError, match="unknown data mixture") as error:
        get_mixture("oxe_magic_soup_extra")
    message = str(error.value)
    assert "oxe_magic_soup_plus_minus" in message and "libero_4_task_suites_no_noops" in message


def test_unknown_dataset_names_the_registered_ones() -> None:
    with pytest.raises(ValueError, match="not registered") as error:
        get_dataset_config("no_such_dataset")
    assert "fractal20220817_data" in str(error.value)


def test_import_dataset_module_from_a_py_file(tmp_path: Path) -> None:
    module = tmp_path / "my_datasets.py"
    module.write_text(
        "from prismatic.vla.datasets.oxe import ActionEncoding, StateEncoding, register_dataset\n"
        "register_dataset('file_robot', {'image_obs_keys': {'primary': 'rgb'}, 'state_obs_keys': [],\n"
        "                  'state_encoding': StateEncoding.NONE, 'action_encoding': ActionEncoding.EEF_POS},\n"
        "                 lambda traj: traj)\n"
    )
    import_dataset_module(str(module))
    assert get_dataset_config("file_robot")["image_obs_keys"]["primary"] == "rgb"
    sys.modules.pop("_prismatic_user_datasets_my_datasets", None)


def test_import_dataset_module_by_dotted_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "dotted_robot_datasets.py").write_text(
        "from prismatic.vla.datasets.oxe import register_mixture\n"
        "register_mixture('dotted_mix', [('kuka', 1.0)])\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    import_dataset_module("dotted_robot_datasets")
    assert get_mixture("dotted_mix") == [("kuka", 1.0)]
    sys.modules.pop("dotted_robot_datasets", None)


def test_import_dataset_module_missing_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        import_dataset_module(str(tmp_path / "missing.py"))
