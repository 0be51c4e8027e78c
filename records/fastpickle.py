"""``pickle`` with numpy arrays as raw bytes and their shape: the snapshot slot and the records' BLOBs.

numpy's own reduction of an array (a reconstruct call, the dtype object, a state tuple) costs
about 15 µs an array on this machine kind; a snapshot or a camera-arm result holds tens of small
arrays. :func:`dumps` writes each non-object array as its bytes, dtype and shape instead;
``pickle.loads`` reads it back (read-only arrays over the pickle's bytes).
"""

from __future__ import annotations

import copyreg
import io
import pickle
from collections.abc import Sequence
from typing import Any

import numpy as np


def _array(data: bytes, shape: tuple[int, ...], dtype: str) -> np.ndarray:
    """An array pickled by :func:`dumps`: read-only, over the pickle's bytes."""
    return np.frombuffer(data, dtype=dtype).reshape(shape)


def _reduce_array(a: np.ndarray) -> tuple[Any, ...]:
    if a.dtype.hasobject:
        return a.__reduce_ex__(pickle.HIGHEST_PROTOCOL)  # type: ignore[return-value]
    return _array, (a.tobytes(), a.shape, a.dtype.str)


class _Pickler(pickle.Pickler):
    dispatch_table = copyreg.dispatch_table.copy()
    dispatch_table[np.ndarray] = _reduce_array


def dumps(obj: Any) -> bytes:
    """``pickle.dumps`` (highest protocol) with numpy arrays as raw bytes (module docstring)."""
    f = io.BytesIO()
    _Pickler(f, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)
    return f.getvalue()


def dumps_many(objs: Sequence[Any]) -> list[bytes]:
    """:func:`dumps` of each of ``objs`` (one pickler for all: each pickle stands alone)."""
    f = io.BytesIO()
    p = _Pickler(f, protocol=pickle.HIGHEST_PROTOCOL)
    out = []
    for obj in objs:
        p.dump(obj)
        out.append(f.getvalue())
        f.seek(0)
        f.truncate()
        p.clear_memo()
    return out
