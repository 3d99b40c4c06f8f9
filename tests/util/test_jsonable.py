import json
from enum import Enum
from pathlib import Path

import numpy as np
import pytest

from prismatic.util.jsonable import to_jsonable, write_json_atomic
from prismatic.vla.normalization import NormalizationType


class Color(Enum):
    RED = 1


def test_json_types_only() -> None:
    value = {"a": (1, Path("x/y")), 2: np.arange(3, dtype=np.float32), "s": np.int64(4), "e": Color.RED,
             "n": NormalizationType.BOUNDS, "none": None, "nested": [{"p": Path("/z")}]}
    out = to_jsonable(value)
    assert out == {"a": [1, "x/y"], "2": [0.0, 1.0, 2.0], "s": 4, "e": 1, "n": "bounds", "none": None,
                   "nested": [{"p": "/z"}]}
    assert json.loads(json.dumps(out)) == out
    assert type(out["s"]) is int


def test_unknown_objects_pass_through_or_go_to_default() -> None:
    obj = object()
    assert to_jsonable([obj])[0] is obj
    assert to_jsonable({"o": obj}, default=str) == {"o": str(obj)}


def test_write_json_atomic_never_leaves_a_partial_file(tmp_path: Path) -> None:
    path = tmp_path / "stats.json"
    write_json_atomic(path, {"a": [1.0, 2.0]})
    with pytest.raises(TypeError):
        write_json_atomic(path, {"a": object()})  # fails mid-dump
    assert json.loads(path.read_text()) == {"a": [1.0, 2.0]}
    assert [p.name for p in tmp_path.iterdir()] == ["stats.json"]
