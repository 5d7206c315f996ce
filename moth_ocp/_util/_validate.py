"""Validation helpers: every error names the owner and field, and for arrays the row and column."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["check_finite", "int_field", "check_batch"]


def check_finite(owner: str, name: str, value: object) -> float:
    """``float(value)``; TypeError if it is not a real number, ValueError if not finite."""
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise TypeError(f"{owner}.{name} must be a real number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{owner}.{name} must be finite, got {v!r}")
    return v


def int_field(owner: str, name: str, v: object, lo: int, hi: int | None = None) -> int:
    """``int(v)`` checked to be an integer (not bool) in ``[lo, hi]``."""
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise TypeError(f"{owner}.{name} must be an integer, got {v!r}")
    v = int(v)
    if v < lo or (hi is not None and v > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{owner}.{name} must be {rng}, got {v}")
    return v


def check_batch(name: str, a: object, ncol: int, colnames: Sequence[str] | None = None) -> np.ndarray:
    """Validate a float batch (N, ncol): shape, dtype and finiteness; errors name row and column
    (and the column's name when ``colnames`` is given).  Returns a C-contiguous float64 copy/view."""
    try:
        arr = np.asarray(a)
    except Exception as e:  # pragma: no cover - numpy raises many types
        raise TypeError(f"{name}: cannot be read as an array ({e})") from None
    if arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
        raise TypeError(f"{name}: expected real numbers, got dtype {arr.dtype}")
    arr = arr.astype(np.float64, copy=False)
    if arr.ndim != 2 or arr.shape[1] != ncol:
        raise ValueError(f"{name}: expected shape (N, {ncol}), got {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        cname = f" ({colnames[c]})" if colnames else ""
        raise ValueError(f"{name}: non-finite value {float(arr[r, c])!r} at row {r}, column {c}{cname}"
                         f" ({int(bad.sum())} non-finite entries in all)")
    return np.ascontiguousarray(arr)
