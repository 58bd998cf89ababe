"""Values made JSON-ready in one place: numpy scalars and arrays, paths, NaN, nested containers."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np


def to_jsonable(value: Any, strict: bool = True) -> Any:
    """`value` with numpy scalars/arrays → Python numbers/lists, paths → str, NaN/±inf → None (JSON has no NaN).

    Dict keys become strings. Anything else that JSON cannot hold raises TypeError when `strict`, or becomes
    its `str()` otherwise (for free-form metadata, where losing an odd value beats refusing the whole file).
    """
    if isinstance(value, dict):
        return {str(k): to_jsonable(v, strict) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v, strict) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist(), strict)
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, Path):
        return str(value)
    if strict:
        raise TypeError(f"{type(value).__name__} is not JSON serialisable")
    return str(value)
