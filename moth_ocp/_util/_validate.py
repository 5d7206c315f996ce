"""Validation helpers: every error names the owner and field, and for arrays the row and column."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["check_finite", "int_field", "check_batch", "as_rectangular"]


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


def as_rectangular(name: str, a: object) -> np.ndarray:
    """``np.asarray(a)``; a ragged nested list (rows of different lengths) is a ValueError that
    names the argument and the first row whose length differs."""
    try:
        return np.asarray(a)
    except ValueError as e:
        where = ""
        if isinstance(a, (list, tuple)) and a:
            try:
                lens = [len(r) for r in a]
                bad = next(i for i, k in enumerate(lens) if k != lens[0])
                where = f": row {bad} has {lens[bad]} values, row 0 has {lens[0]}"
            except (TypeError, StopIteration):
                pass
        raise ValueError(f"{name}: not a rectangular array{where} (every row needs the same number of "
                         f"values; numpy: {e})") from None
    except Exception as e:  # pragma: no cover - numpy raises many types
        raise TypeError(f"{name}: cannot be read as an array ({e})") from None


def check_batch(name: str, a: object, ncol: int, colnames: Sequence[str] | None = None) -> np.ndarray:
    """Validate a float batch (N, ncol): shape, dtype and finiteness; errors name row and column
    (and the column's name when ``colnames`` is given).  Returns a C-contiguous float64 copy/view."""
    arr = as_rectangular(name, a)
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
