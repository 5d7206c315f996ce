"""The seed pipeline rebuilt independently of this package (issue 12): scipy odeint at its default
settings on a numba right-hand side typed from the equations of motion (docs/model.md,
/work/shared/spec/moth_model.md), one process per core, as the paper's generator did.

Nothing here comes from ``moth_ocp``: not the CasADi graph, not the block elimination of the mass
matrix, not the parameters object.  The right-hand side builds M(q) and h(q, q', u) literally and
calls ``numpy.linalg.solve``, the way a researcher writing it from Table S1 and the paper would.
``benchmarks._odeint_seed`` is the other rebuild, whose right-hand side is our compiled graph
translated to numba (faster, and therefore the harder baseline); the throughput benchmark times
both.

Units: CGS (cm, g, s) and rad; states (x, xdot, y, ydot, theta, thetadot, phi, phidot), controls
(F [g cm/s^2], alpha [rad], tau [g cm^2/s^2]).
"""

from __future__ import annotations

import math
import warnings

import numpy as np

# Table S1 with g = 980 cm/s^2 (the paper's 14075.8 for g is a copy of c)
L1, L2, L3 = 0.9, 1.9, 0.75
RHO_HEAD, RHO_BUTT, RHO_AIR, MU_AIR = 0.9, 0.4, 0.00118, 0.000186
A_HEAD, B_HEAD, A_BUTT, B_BUTT = 0.9, 0.5, 1.9, 0.75
K_SPRING, C_DAMP, G, BETA_R = 23000.0, 14075.8, 980.0, 0.0
# Table S2
M1 = RHO_HEAD * (4.0 / 3.0) * math.pi * B_HEAD**2 * A_HEAD
M2 = RHO_BUTT * (4.0 / 3.0) * math.pi * B_BUTT**2 * A_BUTT
I1 = 0.2 * M1 * B_HEAD**2 * (1.0 + (A_HEAD / B_HEAD) ** 2)
I2 = 0.2 * M2 * B_BUTT**2 * (1.0 + (A_BUTT / B_BUTT) ** 2)
S_HEAD = math.pi * B_HEAD**2
S_BUTT = math.pi * B_BUTT**2

_RHS = None


def _rhs_py(y, t, u):
    """dy/dt (8,) for the state y (8,) and control u (3,) at time t (s; the ODE is autonomous)."""
    xd, yd, th, thd, ph, phd = y[1], y[3], y[4], y[5], y[6], y[7]
    F, alpha, tau = u[0], u[1], u[2]
    speed = math.sqrt(xd * xd + yd * yd)
    if speed > 0.0:  # Cd = 24/Re + 6/(1+sqrt Re) + 0.4; D |v| stays finite as |v| -> 0
        re_h = RHO_AIR * speed * 2.0 * B_HEAD / MU_AIR
        re_b = RHO_AIR * speed * 2.0 * B_BUTT / MU_AIR
        cd_h = 24.0 / re_h + 6.0 / (1.0 + math.sqrt(re_h)) + 0.4
        cd_b = 24.0 / re_b + 6.0 / (1.0 + math.sqrt(re_b)) + 0.4
        D = 0.5 * RHO_AIR * (cd_h * S_HEAD + cd_b * S_BUTT)
        fx, fy = D * abs(xd) * xd, D * abs(yd) * yd
    else:
        fx = fy = 0.0
    sth, cth, sph, cph = math.sin(th), math.cos(th), math.sin(ph), math.cos(ph)
    M = np.zeros((4, 4))
    M[0, 0] = M[1, 1] = M1 + M2
    M[0, 2] = M[2, 0] = -L1 * M1 * sth
    M[0, 3] = M[3, 0] = -L2 * M2 * sph
    M[1, 2] = M[2, 1] = L1 * M1 * cth
    M[1, 3] = M[3, 1] = L2 * M2 * cph
    M[2, 2] = I1 + L1 * L1 * M1
    M[3, 3] = I2 + L2 * L2 * M2
    sp = K_SPRING * (ph - th - math.pi - BETA_R) + C_DAMP * (phd - thd)
    h = np.empty(4)
    h[0] = -F * math.cos(alpha + th) + fx - L1 * M1 * cth * thd**2 - L2 * M2 * cph * phd**2
    h[1] = (G * (M1 + M2) + fy - L1 * M1 * sth * thd**2 - F * math.sin(alpha + th)
            - L2 * M2 * sph * phd**2)
    h[2] = -tau + G * L1 * M1 * cth - sp - F * L3 * math.sin(alpha)
    h[3] = tau + G * L2 * M2 * cph + sp
    qdd = np.linalg.solve(M, -h)
    out = np.empty(8)
    out[0], out[1], out[2], out[3] = xd, qdd[0], yd, qdd[1]
    out[4], out[5], out[6], out[7] = thd, qdd[2], phd, qdd[3]
    return out


def rhs_numpy(y: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The same right-hand side without numba (for tests): y (8,), u (3,) -> dy/dt (8,)."""
    return _rhs_py(np.asarray(y, dtype=np.float64), 0.0, np.asarray(u, dtype=np.float64))


def init_worker() -> None:
    """numba-compile the right-hand side in this process (once)."""
    global _RHS
    import numba

    rhs = numba.njit(cache=False)(_rhs_py)
    rhs(np.zeros(8), 0.0, np.zeros(3))
    _RHS = rhs


def integrate_rows(args: tuple[np.ndarray, np.ndarray, float]) -> np.ndarray:
    """odeint at its defaults on each row of x0 (n, 8) with u (n, 3) over [0, T] s; xf (n, 8)."""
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
