"""Plain JSON values from what a trial carries (numpy scalars and arrays, enums, tuples, dataclasses),
and JSON values without the non-finite floats JSON cannot carry."""

from __future__ import annotations

import dataclasses
import enum
import math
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


def finite(obj: Any) -> Any:
    """JSON values ``obj`` with every non-finite float as None (JSON has no NaN; a metric may be one)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v) for v in obj]
    return obj
