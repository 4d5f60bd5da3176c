"""Values as plain JSON, the one rule every JSON output of a run follows: mappings with string
keys, tuples and arrays as lists, numpy scalars as Python numbers, paths as strings, and NaN or
infinite floats as null (JSON has neither)."""
from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np


def json_float(x: Any) -> float | None:
    """JSON-safe float (NaN / inf become null; a value that is no number, null too)."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def plain_json(value: Any) -> Any:
    """`value` as plain JSON values, recursively (module docstring)."""
    if isinstance(value, Mapping):
        return {str(k): plain_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain_json(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return json_float(value)
    if isinstance(value, Path):
        return str(value)
    return value
