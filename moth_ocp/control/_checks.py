"""Validation of the controllers' settings (errors name the settings class and field).
"""

from __future__ import annotations

import math

__all__ = ["check_positive", "check_vector", "check_range"]


def check_positive(owner: str, name: str, v, integer: bool = False) -> None:
    ok = isinstance(v, int) if integer else isinstance(v, (int, float))
    if not ok or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
        kind = "a positive integer" if integer else "a positive number"
        raise ValueError(f"{owner}.{name} must be {kind}, got {v!r}")


def check_vector(owner: str, name: str, v, n: int, nonneg: bool = True) -> tuple[float, ...]:
    try:
        t = tuple(float(a) for a in v)
    except (TypeError, ValueError):
        raise TypeError(f"{owner}.{name} must be a sequence of {n} numbers, got {v!r}") from None
    if len(t) != n or not all(math.isfinite(a) for a in t) or (nonneg and any(a < 0 for a in t)):
        raise ValueError(f"{owner}.{name} must be {n} finite{' non-negative' if nonneg else ''} numbers,"
                         f" got {v!r}")
    return t


def check_range(owner: str, name: str, v) -> tuple[float, float]:
    lo, hi = check_vector(owner, name, v, 2, nonneg=False)
    if lo > hi:
        raise ValueError(f"{owner}.{name}: low {lo} > high {hi}")
    return lo, hi
