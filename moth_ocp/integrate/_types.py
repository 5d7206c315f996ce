"""Result types of the integrators: the per-trajectory :class:`Status` and :class:`SimResult`."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Status", "SimResult", "STATUS_NAMES"]


class Status(enum.IntEnum):
    """Per-trajectory outcome (stored as int8 in datasets)."""

    OK = 0  # certified by the requested method
    FALLBACK = 1  # fast method's check failed; recomputed and certified by the reference
    FAILED = 2  # no method could certify it; the state is NaN and must not be used


@dataclass(frozen=True)
class SimResult:
    """Result of :func:`simulate`.

    xf: (N, 8) final states at t = horizon, STATE_NAMES order, CGS units (NaN where FAILED).
    status: (N,) int8, values of :class:`Status`.
    xs: (N, T, 8) states on ``t_eval`` (only when ``t_eval`` was given), else None.
    t: (T,) the time grid in s, or None.
    method: the method that was asked for.
    info: counters (e.g. steps taken, fallbacks).
    """

    xf: np.ndarray
    status: np.ndarray
    xs: np.ndarray | None = None
    t: np.ndarray | None = None
    method: str = "fast"
    info: dict = field(default_factory=dict)

    @property
    def ok(self) -> np.ndarray:
        """(N,) bool: trajectory is certified (OK or FALLBACK)."""
        return self.status != Status.FAILED


STATUS_NAMES: dict[int, str] = {int(s): s.name for s in Status}  # code -> name, as stored in files
