"""The reference integrator: CasADi CVODES (BDF, Newton with the exact Jacobian) at tight tolerance.

One trajectory that CVODES cannot finish is marked FAILED, never returned as good.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

import numpy as np

from .._util import Interrupt, interruptible, per_thread
from ..model import NX, MothParams
from ._types import Status

if TYPE_CHECKING:
    import casadi as ca

__all__ = ["REFERENCE_RTOL", "REFERENCE_ATOL", "reference_integrate"]

REFERENCE_RTOL = 1e-12
REFERENCE_ATOL = 1e-12


def _cvodes(params: MothParams, grid: tuple[float, ...], rtol: float, atol: float) -> ca.Function:
    import casadi as ca  # here: the fast method's processes never load CasADi

    from ..model import build_model

    m = build_model(params)
    opts: dict[str, Any] = {"abstol": atol, "reltol": rtol, "max_num_steps": 200000,
                            "newton_scheme": "direct", "linear_solver": "csparse",
                            "disable_internal_warnings": True}
    return ca.integrator("moth_cvodes", "cvodes", {"x": m.x, "p": m.u, "ode": m.xdot}, 0.0,
                         list(grid), opts)


def reference_integrate(x0: np.ndarray, u: np.ndarray, params: MothParams, grid: np.ndarray,
                        rtol: float = REFERENCE_RTOL, atol: float = REFERENCE_ATOL,
                        workers: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """CVODES on validated arrays.  Returns (xs (N, T, 8), status (N,)).  Failed rows are NaN."""
    n = x0.shape[0]
    key = (params, tuple(float(g) for g in grid), float(rtol), float(atol))
    T = len(grid)
    xs = np.full((n, T, NX), np.nan)
    status = np.zeros(n, dtype=np.int8)

    guard: Interrupt | None = None  # the serial loop's (main thread: CVODES swallows a Ctrl-C)

    def one(i: int) -> None:
        f = per_thread(_cvodes, *key)
        try:
            r = f(x0=x0[i], p=u[i])
            out = np.array(r["xf"]).reshape(NX, T).T
        except RuntimeError:
            if guard is not None and guard.requested:
                raise KeyboardInterrupt from None  # stopped by a Ctrl-C, not a failed row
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
        with interruptible() as guard:
            for i in range(n):
                one(i)
    return xs, status
