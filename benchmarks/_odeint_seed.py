"""The seed pipeline, rebuilt for comparison: scipy odeint at its default settings on the moth
ODE with a numba-compiled right-hand side (translated from the CasADi graph, not re-typed), one
process per core — as the paper's generator did."""

from __future__ import annotations

import warnings

import numpy as np

_RHS = None


def init_worker() -> None:
    """Compile the right-hand side in this process (once)."""
    global _RHS
    import numba

    import moth_ocp as mo
    from moth_ocp.integrate import python_function

    m = mo.build_model()
    core = numba.njit(cache=False)(python_function(m.rhs, "moth_rhs"))

    @numba.njit
    def rhs(y, t, u):
        out = np.empty(8)
        core(y, u, out)
        return out

    rhs(np.zeros(8), 0.0, np.zeros(3))
    _RHS = rhs


def integrate_rows(args: tuple[np.ndarray, np.ndarray, float]) -> np.ndarray:
    """odeint on each row of x0 (n, 8) with u (n, 3) over [0, T]; returns xf (n, 8)."""
    from scipy.integrate import odeint

    if _RHS is None:
        init_worker()
    x0, u, T = args
    out = np.empty_like(x0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "Excess work done": the seed pipeline ignored it
        for i in range(len(x0)):
            out[i] = odeint(_RHS, x0[i], [0.0, T], args=(u[i],))[-1]
    return out
