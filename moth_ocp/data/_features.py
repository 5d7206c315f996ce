"""The networks' view of a trajectory: the paper's 10 inputs and 7 outputs, and a min-max scaler.

Inputs (10), the paper's order: xdot_i, ydot_i, phi_i, theta_i, phidot_i, thetadot_i,
x_f, y_f, phi_f, theta_f.  Outputs (7): Fx, Fy, tau, xdot_f, ydot_f, phidot_f, thetadot_f,
with Fx = F cos(alpha), Fy = F sin(alpha).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .._util import as_batch

__all__ = ["INPUT_NAMES", "OUTPUT_NAMES", "INPUT_UNITS", "OUTPUT_UNITS", "network_inputs",
           "network_outputs", "controls_from_outputs", "MinMaxScaler"]

INPUT_NAMES = ("xdot_i", "ydot_i", "phi_i", "theta_i", "phidot_i", "thetadot_i",
               "x_f", "y_f", "phi_f", "theta_f")
INPUT_UNITS = ("cm/s", "cm/s", "rad", "rad", "rad/s", "rad/s", "cm", "cm", "rad", "rad")
OUTPUT_NAMES = ("Fx", "Fy", "tau", "xdot_f", "ydot_f", "phidot_f", "thetadot_f")
OUTPUT_UNITS = ("g*cm/s^2", "g*cm/s^2", "g*cm^2/s^2", "cm/s", "cm/s", "rad/s", "rad/s")

# state index: x=0 xdot=1 y=2 ydot=3 theta=4 thetadot=5 phi=6 phidot=7
_IN_FROM_X0 = [1, 3, 6, 4, 7, 5]
_IN_FROM_XF = [0, 2, 6, 4]
_OUT_FROM_XF = [1, 3, 7, 5]


def _as2d(name: str, a: ArrayLike, ncol: int) -> np.ndarray:
    # non-finite entries pass: a dataset's failed rows are NaN
    return as_batch(a, name, ncol, finite=False)


def network_inputs(x0: ArrayLike, xf: ArrayLike) -> np.ndarray:
    """x0 (N, 8), xf (N, 8) -> network inputs (N, 10) in INPUT_NAMES order.

    The initial position (x_i, y_i) is not an input: the model is translation invariant and
    datasets start at x = y = 0; for a general x0 the final position is taken relative to it.
    """
    x0 = _as2d("x0", x0, 8)
    xf = _as2d("xf", xf, 8)
    if len(x0) != len(xf):
        raise ValueError(f"x0 and xf differ in length: {len(x0)} vs {len(xf)}")
    fin = xf[:, _IN_FROM_XF].copy()
    fin[:, 0] -= x0[:, 0]
    fin[:, 1] -= x0[:, 2]
    return np.concatenate([x0[:, _IN_FROM_X0], fin], axis=1)


def network_outputs(u: ArrayLike, xf: ArrayLike) -> np.ndarray:
    """u (N, 3) = (F, alpha, tau), xf (N, 8) -> network outputs (N, 7) in OUTPUT_NAMES order."""
    u = _as2d("u", u, 3)
    xf = _as2d("xf", xf, 8)
    if len(u) != len(xf):
        raise ValueError(f"u and xf differ in length: {len(u)} vs {len(xf)}")
    F, alpha, tau = u[:, 0], u[:, 1], u[:, 2]
    return np.concatenate([np.stack([F * np.cos(alpha), F * np.sin(alpha), tau], axis=1),
                           xf[:, _OUT_FROM_XF]], axis=1)


def controls_from_outputs(y: ArrayLike) -> np.ndarray:
    """Network outputs (N, 7) (or at least the first 3 columns) -> controls (N, 3) = (F, alpha, tau).

    alpha is returned in [0, 2 pi).
    """
    y = np.asarray(y, dtype=np.float64)
    if y.ndim != 2 or y.shape[1] < 3:
        raise ValueError(f"outputs must have shape (N, >=3), got {y.shape}")
    F = np.hypot(y[:, 0], y[:, 1])
    alpha = np.mod(np.arctan2(y[:, 1], y[:, 0]), 2 * np.pi)
    return np.stack([F, alpha, y[:, 2]], axis=1)


@dataclass(frozen=True)
class MinMaxScaler:
    """Column-wise affine map of [lo, hi] onto [-0.5, 0.5] (the paper's scaling).

    Fit on training rows only.  Saved as JSON or inside HDF5 attributes; never pickled.

    >>> s = MinMaxScaler.fit(np.array([[0.0, 10.0], [2.0, 20.0]]))
    >>> s.transform(np.array([[1.0, 20.0]])).tolist()
    [[0.0, 0.5]]
    """

    lo: np.ndarray  # (d,)
    hi: np.ndarray  # (d,)

    def __post_init__(self) -> None:
        lo = np.asarray(self.lo, dtype=np.float64).ravel()
        hi = np.asarray(self.hi, dtype=np.float64).ravel()
        if lo.shape != hi.shape:
            raise ValueError(f"MinMaxScaler: lo {lo.shape} and hi {hi.shape} differ in shape")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError("MinMaxScaler: lo/hi must be finite")
        if np.any(hi < lo):
            raise ValueError(f"MinMaxScaler: hi < lo in column(s) {np.flatnonzero(hi < lo).tolist()}")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    @classmethod
    def fit(cls, a: ArrayLike) -> MinMaxScaler:
        """Fit on a (N, d) array (the training rows)."""
        a = np.asarray(a, dtype=np.float64)
        if a.ndim != 2 or a.shape[0] == 0:
            raise ValueError(f"MinMaxScaler.fit needs a non-empty (N, d) array, got {a.shape}")
        bad = ~np.isfinite(a)
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise ValueError(f"MinMaxScaler.fit: non-finite value at row {r}, column {c}")
        return cls(a.min(axis=0), a.max(axis=0))

    @property
    def _span(self) -> np.ndarray:
        span = self.hi - self.lo
        return np.where(span > 0, span, 1.0)  # a constant column maps to -0.5

    def transform(self, a: ArrayLike) -> np.ndarray:
        """(N, d) physical -> (N, d) scaled to [-0.5, 0.5] on the training range."""
        a = np.asarray(a, dtype=np.float64)
        if a.shape[-1] != self.lo.size:
            raise ValueError(f"MinMaxScaler.transform: expected {self.lo.size} columns, got {a.shape}")
        return (a - self.lo) / self._span - 0.5

    def inverse_transform(self, a: ArrayLike) -> np.ndarray:
        """(N, d) scaled -> (N, d) physical."""
        a = np.asarray(a, dtype=np.float64)
        if a.shape[-1] != self.lo.size:
            raise ValueError(f"MinMaxScaler.inverse_transform: expected {self.lo.size} columns, "
                             f"got {a.shape}")
        return (a + 0.5) * self._span + self.lo

    def to_json(self) -> str:
        return json.dumps({"lo": self.lo.tolist(), "hi": self.hi.tolist()})

    @classmethod
    def from_json(cls, s: str) -> MinMaxScaler:
        try:
            return cls.from_dict(json.loads(s))
        except (KeyError, TypeError, json.JSONDecodeError) as e:
            raise ValueError(f"MinMaxScaler.from_json: not a saved scaler ({e})") from None

    @classmethod
    def from_dict(cls, d: dict) -> MinMaxScaler:
        """From ``{"lo": [...], "hi": [...]}`` (as in networks-file metadata); KeyError/TypeError if not."""
        return cls(np.array(d["lo"], dtype=np.float64), np.array(d["hi"], dtype=np.float64))
