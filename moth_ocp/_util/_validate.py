"""Validation helpers: every error names the owner and field, and for arrays the row and column."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["check_finite", "int_field", "as_batch", "as_rectangular", "check_batch", "first_bad",
           "check_positive", "check_vector", "check_range"]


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


def first_bad(bad: np.ndarray) -> tuple[int, int] | None:
    """(row, column) of the first True of a 2-D boolean mask (row-major order), or None."""
    if not bad.any():
        return None
    r, c = np.argwhere(bad)[0]
    return int(r), int(c)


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


def as_batch(value: object, name: str, width: int, *, columns: Sequence[str] | None = None,
             allow_1d: bool = False, n_rows: int | None = None, n_rows_of: str = "x0",
             finite: bool = True) -> np.ndarray:
    """``value`` as a C-contiguous float64 batch (N, width): the one input validator of moth_ocp.

    TypeError when it is not an array of real numbers; ValueError for a wrong shape, a wrong row
    count (``n_rows``, the rows of the argument ``n_rows_of``) or, with ``finite``, the first
    non-finite entry, named by row and column (and by the column's name when ``columns`` is given).
    allow_1d: a single row (width,) is accepted as (1, width).
    """
    arr = as_rectangular(name, value)
    if arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
        raise TypeError(f"{name}: expected real numbers, got dtype {arr.dtype}")
    arr = arr.astype(np.float64, copy=False)
    shape = arr.shape
    if allow_1d and arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != width:
        want = f"({width},) or (N, {width})" if allow_1d else f"(N, {width})"
        raise ValueError(f"{name}: expected shape {want}, got {shape}")
    if finite:
        bad = ~np.isfinite(arr)
        rc = first_bad(bad)
        if rc is not None:
            r, c = rc
            cname = f" ({columns[c]})" if columns else ""
            raise ValueError(f"{name}: non-finite value {float(arr[r, c])!r} at row {r}, column {c}{cname}"
                             f" ({int(bad.sum())} non-finite entries in all)")
    if n_rows is not None and arr.shape[0] != n_rows:
        raise ValueError(f"{name}: has {arr.shape[0]} rows but {n_rows_of} has {n_rows}")
    return np.ascontiguousarray(arr)


def check_batch(name: str, a: object, ncol: int, colnames: Sequence[str] | None = None) -> np.ndarray:
    """:func:`as_batch` with the argument order of the integrators: a float batch (N, ncol)."""
    return as_batch(a, name, ncol, columns=colnames)


# settings fields (the controllers' settings classes): errors name the owner and field
def check_positive(owner: str, name: str, v: Any, integer: bool = False) -> None:
    """ValueError unless v is a positive finite number (an int, not bool, when ``integer``)."""
    ok = isinstance(v, int) if integer else isinstance(v, (int, float))
    if not ok or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
        kind = "a positive integer" if integer else "a positive number"
        raise ValueError(f"{owner}.{name} must be {kind}, got {v!r}")


def check_vector(owner: str, name: str, v: Any, n: int, nonneg: bool = True) -> tuple[float, ...]:
    """``v`` as a tuple of n finite floats (non-negative with ``nonneg``)."""
    try:
        t = tuple(float(a) for a in v)
    except (TypeError, ValueError):
        raise TypeError(f"{owner}.{name} must be a sequence of {n} numbers, got {v!r}") from None
    if len(t) != n or not all(math.isfinite(a) for a in t) or (nonneg and any(a < 0 for a in t)):
        raise ValueError(f"{owner}.{name} must be {n} finite{' non-negative' if nonneg else ''} numbers,"
                         f" got {v!r}")
    return t


def check_range(owner: str, name: str, v: Any) -> tuple[float, float]:
    """``v`` as (lo, hi) finite floats with lo <= hi."""
    lo, hi = check_vector(owner, name, v, 2, nonneg=False)
    if lo > hi:
        raise ValueError(f"{owner}.{name}: low {lo} > high {hi}")
    return lo, hi
