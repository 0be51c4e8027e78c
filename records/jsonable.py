"""Plain JSON values from what a trial carries (numpy scalars and arrays, enums, tuples, dataclasses)."""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

import numpy as np


def to_json(v: Any) -> Any:
    """``v`` as JSON-able Python values; a value of an unknown type becomes its ``repr``."""
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    if isinstance(v, dict):
        return {str(k): to_json(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, set, frozenset)):
        return [to_json(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, enum.Enum):
        return to_json(v.value)
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: to_json(getattr(v, f.name)) for f in dataclasses.fields(v)}
    return repr(v)
