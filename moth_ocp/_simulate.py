"""Public batch simulation API: ``simulate(x0, u, params=..., method=...)``.

Methods:
    "reference": CasADi CVODES (BDF, Newton with the exact Jacobian) at tight tolerance; one
        trajectory that CVODES cannot finish is marked FAILED, never returned as good.
    "fast": compiled, per-trajectory adaptive Rosenbrock method generated from the same
        symbolic model (see ``_rosenbrock.py``); every trajectory carries a local-error check and
        one that fails it is recomputed with the reference (status FALLBACK) or flagged FAILED.
"""

from __future__ import annotations

import enum
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ._model import NU, NX, build_model
from ._params import STATE_NAMES, MothParams

__all__ = ["Status", "SimResult", "simulate", "check_batch", "reference_integrate", "per_thread"]

REFERENCE_RTOL = 1e-12
REFERENCE_ATOL = 1e-12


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


def check_batch(name: str, a, ncol: int, colnames=None) -> np.ndarray:
    """Validate a float batch (N, ncol): shape, dtype and finiteness; errors name row and column.

    colnames: names of the columns for the messages (default: the state or control names when
    ncol is 8 or 3).
    """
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
        cols = colnames or (STATE_NAMES if ncol == NX else ("F", "alpha", "tau") if ncol == NU else None)
        cname = f" ({cols[c]})" if cols else ""
        raise ValueError(f"{name}: non-finite value {float(arr[r, c])!r} at row {r}, column {c}{cname}"
                         f" ({int(bad.sum())} non-finite entries in all)")
    return np.ascontiguousarray(arr)


def _check_grid(t_eval, horizon: float) -> np.ndarray:
    t = np.asarray(t_eval, dtype=np.float64).ravel()
    if t.size == 0:
        raise ValueError("t_eval: empty time grid")
    if not np.all(np.isfinite(t)):
        raise ValueError("t_eval: non-finite time")
    if t[0] < 0 or t[-1] > horizon * (1 + 1e-12) or np.any(np.diff(t) <= 0):
        raise ValueError(f"t_eval must be strictly increasing within [0, {horizon}] s")
    return t


def _cvodes(params: MothParams, grid: tuple[float, ...], rtol: float, atol: float) -> ca.Function:
    m = build_model(params)
    opts = {"abstol": atol, "reltol": rtol, "max_num_steps": 200000, "newton_scheme": "direct",
            "linear_solver": "csparse", "disable_internal_warnings": True}
    return ca.integrator("moth_cvodes", "cvodes", {"x": m.x, "p": m.u, "ode": m.xdot}, 0.0,
                         list(grid), opts)


_TLS = threading.local()


def per_thread(factory, *key):
    """``factory(*key)``, built once per thread and key.

    A casadi Function's working memory is not shared between threads, so every thread gets its
    own CVODES / Ipopt instance.
    """
    cache = getattr(_TLS, "cache", None)
    if cache is None:
        cache = _TLS.cache = {}
    k = (factory, *key)
    obj = cache.get(k)
    if obj is None:
        obj = cache[k] = factory(*key)
    return obj


def reference_integrate(x0: np.ndarray, u: np.ndarray, params: MothParams, grid: np.ndarray,
                        rtol: float = REFERENCE_RTOL, atol: float = REFERENCE_ATOL,
                        workers: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """CVODES on validated arrays.  Returns (xs (N, T, 8), status (N,)).  Failed rows are NaN."""
    n = x0.shape[0]
    key = (params, tuple(float(g) for g in grid), float(rtol), float(atol))
    T = len(grid)
    xs = np.full((n, T, NX), np.nan)
    status = np.zeros(n, dtype=np.int8)

    def one(i: int) -> None:
        f = per_thread(_cvodes, *key)
        try:
            r = f(x0=x0[i], p=u[i])
            out = np.array(r["xf"]).reshape(NX, T).T
        except RuntimeError:
            status[i] = Status.FAILED
            return
        if np.all(np.isfinite(out)):
            xs[i] = out
        else:
            status[i] = Status.FAILED

    workers = workers or min(os.cpu_count() or 1, 8)
    if workers > 1 and n > 1:
        with ThreadPoolExecutor(workers) as ex:  # casadi releases the GIL inside the solver
            list(ex.map(one, range(n)))
    else:
        for i in range(n):
            one(i)
    return xs, status


def simulate(x0, u, *, params: MothParams | None = None, method: str = "fast",
             horizon: float | None = None, t_eval=None, rtol: float | None = None,
             atol: float | None = None, fallback: bool = True,
             workers: int | None = None, max_steps: int | None = None) -> SimResult:
    """Integrate a batch of trajectories with controls held constant.

    Args:
        x0: (N, 8) initial states (or one state (8,)), STATE_NAMES order, CGS units.
        u: (N, 3) controls (F [g cm/s^2], alpha [rad], tau [g cm^2/s^2]) (or one (3,)).
        params: model parameters (default: Table S1).
        method: "fast" (compiled Rosenbrock, default) or "reference" (CVODES).
        horizon: integration time in s (default: one wing stroke, params.dt = 0.02).
        t_eval: optional increasing time grid in [0, horizon]; then ``xs`` (N, T, 8) is returned.
        rtol, atol: tolerances (defaults: fast 3e-7, with atol relative to the per-state scale
            ``_rosenbrock.STATE_SCALE`` (or an (8,) array in state units);
            reference 1e-12/1e-12).
        fallback: recompute uncertified fast trajectories with the reference (else FAILED).
        workers: threads (default: all cores).
        max_steps: step limit per trajectory for the fast method (default 20000); a trajectory
            that needs more is uncertified (then recomputed or FAILED, see ``fallback``).

    Returns:
        :class:`SimResult`; with a single (8,) state, xf is (8,) and status a 0-d array.

    States outside the sampling box (Table S3) are integrated all the same; the model is valid
    for any finite state, and every result is checked by the integrator's error control.
    """
    p = MothParams() if params is None else params
    if not isinstance(p, MothParams):
        raise TypeError(f"simulate: params must be a MothParams, got {type(p).__name__}")
    single = np.ndim(x0) == 1
    if single:
        if np.ndim(u) != 1:
            raise ValueError("simulate: a single x0 (8,) needs a single u (3,)")
        x0, u = np.asarray(x0)[None, :], np.asarray(u)[None, :]
    x0 = check_batch("x0", x0, NX)
    u = check_batch("u", u, NU)
    if x0.shape[0] != u.shape[0]:
        raise ValueError(f"simulate: x0 has {x0.shape[0]} rows but u has {u.shape[0]}")
    T = p.dt if horizon is None else float(horizon)
    if not np.isfinite(T) or T <= 0:
        raise ValueError(f"simulate: horizon must be a positive number of seconds, got {horizon!r}")
    grid = np.array([T]) if t_eval is None else _check_grid(t_eval, T)
    if grid[-1] != T:
        grid_int = np.append(grid, T)
    else:
        grid_int = grid
    if method == "reference":
        xs, status = reference_integrate(x0, u, p, grid_int, rtol or REFERENCE_RTOL,
                                         atol or REFERENCE_ATOL, workers)
        info = {"failed": int((status == Status.FAILED).sum())}
    elif method == "fast":
        from ._rosenbrock import fast_integrate

        xs, status, info = fast_integrate(x0, u, p, grid_int, rtol=rtol, atol=atol,
                                          fallback=fallback, workers=workers, max_steps=max_steps)
    else:
        raise ValueError(f"simulate: unknown method {method!r}; use 'fast' or 'reference'")
    xf = xs[:, -1, :]
    xs_out = None if t_eval is None else xs[:, : len(grid), :]
    if single:
        return SimResult(xf[0], status[0], None if xs_out is None else xs_out[0],
                         None if t_eval is None else grid, method, info)
    return SimResult(xf, status, xs_out, None if t_eval is None else grid, method, info)
