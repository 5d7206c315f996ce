"""The collocation transcription shared by the inverse solver and the MPC: 3-stage Radau IIA
(order 5, stage order 3, L-stable) on a graded mesh, the force-vector form of the right-hand side
and the NLP variable scaling of the states."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..model import NU, NX, MothParams, build_model

__all__ = ["RADAU_A", "RADAU_C", "NLP_STATE_SCALE", "radau_mesh", "force_vector_rhs", "radau_equations"]

# Typical magnitudes of the states over one stroke (cm, cm/s, rad, rad/s): NLP variable scaling only
# (not the integrator's tolerance scale, ``integrate.TOLERANCE_SCALE``).
NLP_STATE_SCALE = np.array([30.0, 1500.0, 30.0, 1500.0, 6.0, 50.0, 6.0, 50.0])

_SQ6 = math.sqrt(6.0)
RADAU_C = np.array([(4.0 - _SQ6) / 10.0, (4.0 + _SQ6) / 10.0, 1.0])
RADAU_A = np.array([
    [(88.0 - 7.0 * _SQ6) / 360.0, (296.0 - 169.0 * _SQ6) / 1800.0, (-2.0 + 3.0 * _SQ6) / 225.0],
    [(296.0 + 169.0 * _SQ6) / 1800.0, (88.0 + 7.0 * _SQ6) / 360.0, (-2.0 - 3.0 * _SQ6) / 225.0],
    [(16.0 - _SQ6) / 36.0, (16.0 + _SQ6) / 36.0, 1.0 / 9.0],
])


def radau_mesh(horizon: float, h0: float, growth: float, hmax: float) -> np.ndarray:
    """Graded step sizes (s): h0, h0*growth, ... while below hmax, then uniform steps <= hmax."""
    hs: list[float] = []
    t, h = 0.0, h0
    while h < hmax and t + h < horizon * (1.0 - 1e-12):
        hs.append(h)
        t += h
        h *= growth
    n = max(1, int(math.ceil((horizon - t) / hmax - 1e-9)))
    hs += [(horizon - t) / n] * n
    return np.asarray(hs)


def force_vector_rhs(params: MothParams) -> ca.Function:
    """``moth_rhs_fv(x[8], v[3]) -> xdot[8]`` with v = (Fx, Fy, tau), Fx = F cos(alpha), Fy = F sin(alpha).

    Built from :func:`build_model` by linearity of the dynamics in the force vector:
    f(x; Fx, Fy, tau) = f(x; 0, 0, tau) + Fx (f(x; 1, 0, 0) - f0) + Fy (f(x; 1, pi/2, 0) - f0),
    with f0 = f(x; 0, 0, 0).  Smooth at F = 0, unlike a substitution of F = |(Fx, Fy)|.
    """
    m = build_model(params)
    x = ca.SX.sym("x", NX)
    v = ca.SX.sym("v", NU)
    f0 = m.rhs(x, ca.DM([0.0, 0.0, 0.0]))
    ex = m.rhs(x, ca.DM([1.0, 0.0, 0.0])) - f0
    ey = m.rhs(x, ca.DM([1.0, math.pi / 2.0, 0.0])) - f0
    ft = m.rhs(x, ca.vertcat(0.0, 0.0, v[2]))
    xdot = ft + v[0] * ex + v[1] * ey
    return ca.Function("moth_rhs_fv", [x, v], [xdot], ["x", "v"], ["xdot"])


def radau_equations(f: ca.Function, x0: ca.SX, S: ca.SX, col: int, xk: ca.SX, steps, v: ca.SX,
                    hmax: float) -> tuple[list, ca.SX, int]:
    """Collocation equations of consecutive Radau IIA steps (the one transcription of the inverse
    solver and the MPC): Z_i = X_k + h sum_j a_ij f(Z_j, v), X_{k+1} = Z_3.

    f: ``force_vector_rhs``; x0: (8,) the initial state; S: (8, 3 m) stage states scaled as
    (x - x0) / NLP_STATE_SCALE, this block's start at column ``col``; xk: the state at the block's
    start; steps: step sizes (s); v: (3,) physical (Fx, Fy, tau); hmax: residuals are scaled by
    hmax / h.  Returns (residuals (8,) per stage, the state after the last step, the next column).
    """
    g = []
    for h in steps:
        h = float(h)
        z = [x0 + NLP_STATE_SCALE * S[:, col + i] for i in range(3)]
        fz = [f(zi, v) for zi in z]
        for i in range(3):
            coll = z[i] - xk - h * sum(RADAU_A[i, j] * fz[j] for j in range(3))
            g.append(coll / NLP_STATE_SCALE * (hmax / h))
        xk = z[2]
        col += 3
    return g, xk, col
