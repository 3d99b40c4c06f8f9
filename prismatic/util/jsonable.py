"""One JSON encoding for the library's records: run configs, data-pipeline states and dataset statistics."""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from enum import Enum
from typing import Any

import numpy as np


def to_jsonable(value: Any, default: Callable[[Any], Any] | None = None) -> Any:
    """``value`` with JSON's types only: mappings become dicts with ``str`` keys, lists and tuples lists, NumPy
    arrays and scalars Python lists and numbers, paths strings, (non-``str``) enums their value. Anything else is
    ``default(value)`` when ``default`` is given (e.g. ``str``), else returned as it is (``json.dumps`` then says
    what it cannot encode)."""
    if value is None or isinstance(value, (str, bool, int, float)):
        return value
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v, default) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v, default) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, Enum):
        return to_jsonable(value.value, default)
    return default(value) if default is not None else value
