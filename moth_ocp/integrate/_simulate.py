"""Public batch simulation API: ``simulate(x0, u, params=..., method=...)``.

Methods:
    "reference": CasADi CVODES (BDF, Newton with the exact Jacobian) at tight tolerance; one
        trajectory that CVODES cannot finish is marked FAILED, never returned as good.
    "fast": compiled, per-trajectory adaptive Rosenbrock method generated from the same
        symbolic model (see ``_rosenbrock.py``); every trajectory carries a local-error check and
        one that fails it is recomputed with the reference (status FALLBACK) or flagged FAILED.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .._util import as_rectangular, int_field
from .._util import check_batch as _check_batch
from ..model import CONTROL_NAMES, NU, NX, STATE_NAMES, MothParams
from ._reference import REFERENCE_ATOL, REFERENCE_RTOL, reference_integrate
from ._types import SimResult, Status

__all__ = ["simulate", "check_batch"]


def check_batch(name: str, a: ArrayLike, ncol: int, colnames: Sequence[str] | None = None) -> np.ndarray:
    """Validate a float batch (N, ncol): shape, dtype and finiteness; errors name row and column.

    colnames: names of the columns for the messages (default: the state or control names when
    ncol is 8 or 3).
    """
    cols = colnames or (STATE_NAMES if ncol == NX else CONTROL_NAMES if ncol == NU else None)
    return _check_batch(name, a, ncol, cols)



def _check_grid(t_eval, horizon: float) -> np.ndarray:
    t = np.asarray(t_eval, dtype=np.float64).ravel()
    if t.size == 0:
        raise ValueError("t_eval: empty time grid")
    if not np.all(np.isfinite(t)):
        raise ValueError("t_eval: non-finite time")
    if t[0] < 0 or t[-1] > horizon * (1 + 1e-12) or np.any(np.diff(t) <= 0):
        raise ValueError(f"t_eval must be strictly increasing within [0, {horizon}] s")
    return t


def simulate(x0: ArrayLike, u: ArrayLike, *, params: MothParams | None = None, method: str = "fast",
             horizon: float | None = None, t_eval: ArrayLike | None = None, rtol: float | None = None,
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
        rtol, atol: tolerances (defaults: fast 5e-7, with atol relative to the per-state scale
            ``integrate.TOLERANCE_SCALE`` (or an (8,) array in state units);
            reference 1e-12/1e-12).
        fallback: recompute uncertified fast trajectories with the reference (else FAILED).
        workers: threads (default: all cores; an integer >= 1 otherwise).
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
    if workers is not None:
        workers = int_field("simulate", "workers", workers, 1)
    x0 = as_rectangular("x0", x0)
    u = as_rectangular("u", u)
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
