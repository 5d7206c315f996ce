"""The moth equations of motion, written once, as a CasADi SX expression graph.

Every integrator, the inverse solver and the MPC are derived from :func:`build_model`; there is
no second hand-written copy of these equations anywhere in the package.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca

from ._layout import CONTROL_NAMES, CONTROL_UNITS, NU, NX, STATE_NAMES, STATE_UNITS
from ._params import MothParams

__all__ = ["MothModel", "build_model", "equations", "NX", "NU"]


def _drag_force(p: MothParams, xdot: ca.SX, ydot: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Drag forces (D |xdot| xdot, D |ydot| ydot) in g cm/s^2, with the |v| -> 0 limit.

    D = 1/2 rho_air (Cd_head S_head + Cd_butt S_butt), Cd = 24/Re + 6/(1+sqrt(Re)) + 0.4 and
    Re = rho_air |v| 2b / mu_air.  The Stokes term 24/Re diverges like 1/|v|, but multiplied by
    |xdot| xdot it stays bounded and the drag force tends to 0.  At exactly |v| = 0 the literal
    formula is 0 * inf = NaN; there the force (and its derivative through this branch) is 0.
    The expression is evaluated on a safe speed (1 cm/s) when |v| = 0 so that neither the value
    nor its derivatives produce NaN in the discarded branch.
    """
    v2 = xdot**2 + ydot**2
    moving = v2 > 0
    speed = ca.sqrt(ca.if_else(moving, v2, 1.0))
    D: ca.SX | float = 0.0
    for S, b in ((p.S_head, p.b_head), (p.S_butt, p.b_butt)):
        Re = p.rho_air * speed * 2.0 * b / p.mu_air
        Cd = 24.0 / Re + 6.0 / (1.0 + ca.sqrt(Re)) + 0.4
        D = D + Cd * S
    D = 0.5 * p.rho_air * D
    fx = ca.if_else(moving, D * ca.fabs(xdot) * xdot, 0.0)
    fy = ca.if_else(moving, D * ca.fabs(ydot) * ydot, 0.0)
    return fx, fy


def _solve_mass_matrix(M: ca.SX, r: ca.SX) -> ca.SX:
    """Solve M q'' = r for the moth's 4x4 mass matrix by block elimination.

    M = [[m I2, B], [B^T, D]] with m = m1 + m2 and D diagonal (the translational block is
    m times the identity and the two rotational inertias do not couple directly), so the
    translational accelerations are eliminated and only the 2x2 Schur complement
    S = D - B^T B / m is inverted in closed form.  S is positive definite (M is), so this
    is exact and well conditioned; it gives a much smaller expression graph than a general
    symbolic solve, which matters for every integrator derived from it.
    """
    m = M[0, 0]
    B = M[0:2, 2:4]
    S = M[2:4, 2:4] - (B.T @ B) / m
    rhs_rot = r[2:4] - (B.T @ r[0:2]) / m
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    b0 = (S[1, 1] * rhs_rot[0] - S[0, 1] * rhs_rot[1]) / det
    b1 = (S[0, 0] * rhs_rot[1] - S[1, 0] * rhs_rot[0]) / det
    rot = ca.vertcat(b0, b1)
    trans = (r[0:2] - B @ rot) / m
    return ca.vertcat(trans, rot)


def equations(p: MothParams, x: ca.SX, u: ca.SX, *, solve=None) -> ca.SX:
    """xdot = f(x, u): M(q) q'' = -h(q, q', u) solved for q'' (docs/model.md).

    x: (8,) and u: (3,) CasADi symbols.  solve(M, r): how the 4x4 system is solved (default: the
    block elimination used everywhere; a test passes a general dense solve to compare).
    """
    _, xd, _, yd, th, thd, ph, phd = (x[i] for i in range(NX))
    F, alpha, tau = u[0], u[1], u[2]
    m1, m2, I1, I2, L1, L2, L3 = p.m1, p.m2, p.I1, p.I2, p.L1, p.L2, p.L3
    sth, cth, sph, cph = ca.sin(th), ca.cos(th), ca.sin(ph), ca.cos(ph)
    # the thrust direction alpha + th by the angle-sum identity: the equations need sin(alpha)
    # anyway, and the compiled kernels take the sine and cosine of one angle together
    sal, cal = ca.sin(alpha), ca.cos(alpha)
    c_at = cal * cth - sal * sth  # cos(alpha + th)
    s_at = sal * cth + cal * sth  # sin(alpha + th)

    M = ca.SX(4, 4)
    M[0, 0] = M[1, 1] = m1 + m2
    M[0, 2] = M[2, 0] = -L1 * m1 * sth
    M[0, 3] = M[3, 0] = -L2 * m2 * sph
    M[1, 2] = M[2, 1] = L1 * m1 * cth
    M[1, 3] = M[3, 1] = L2 * m2 * cph
    M[2, 2] = I1 + L1**2 * m1
    M[3, 3] = I2 + L2**2 * m2

    drag_x, drag_y = _drag_force(p, xd, yd)
    Sp = p.K * (ph - th - ca.pi - p.beta_R) + p.c * (phd - thd)  # spring + damper torque
    h = ca.vertcat(
        -F * c_at + drag_x - L1 * m1 * cth * thd**2 - L2 * m2 * cph * phd**2,
        p.g * (m1 + m2) + drag_y - L1 * m1 * sth * thd**2 - F * s_at
        - L2 * m2 * sph * phd**2,
        -tau + p.g * L1 * m1 * cth - Sp - F * L3 * sal,
        tau + p.g * L2 * m2 * cph + Sp,
    )
    qdd = (solve or _solve_mass_matrix)(M, -h)
    return ca.vertcat(xd, qdd[0], yd, qdd[1], thd, qdd[2], phd, qdd[3])


@dataclass(frozen=True, eq=False)
class MothModel:
    """The symbolic model for one parameter set.

    Attributes:
        params: the :class:`MothParams` it was built from.
        x, u: SX symbols, x[8] in STATE_NAMES order, u[3] = (F, alpha, tau).
        xdot: SX expression of the right-hand side, [8].
        rhs: ``casadi.Function('moth_rhs', [x, u], [xdot])``, units per second of each state.
        jac: ``casadi.Function('moth_jac', [x, u], [df_dx (8x8), df_du (8x3)])``.
    """

    params: MothParams
    x: ca.SX
    u: ca.SX
    xdot: ca.SX
    rhs: ca.Function
    jac: ca.Function

    state_names: tuple[str, ...] = STATE_NAMES
    state_units: tuple[str, ...] = STATE_UNITS
    control_names: tuple[str, ...] = CONTROL_NAMES
    control_units: tuple[str, ...] = CONTROL_UNITS
    nx: int = NX
    nu: int = NU

    @property
    def dt(self) -> float:
        """One wing stroke, s."""
        return self.params.dt

    def __repr__(self) -> str:  # short: the SX expressions run to kilobytes
        base = MothParams().to_dict()
        diff = {k: v for k, v in self.params.to_dict().items() if base.get(k) != v}
        ps = ", ".join(f"{k}={v!r}" for k, v in diff.items()) if diff else "defaults"
        return (f"MothModel(nx={self.nx}, nu={self.nu}, params: {ps}, "
                f"rhs={self.rhs.name()}: {self.rhs.n_instructions()} SX instructions)")


@functools.lru_cache(maxsize=32)
def build_model(params: MothParams | None = None) -> MothModel:
    """Build (and cache per parameter set) the CasADi model.

    >>> m = build_model()
    >>> m.rhs.name(), m.rhs.name_in(), m.rhs.name_out()
    ('moth_rhs', ['x', 'u'], ['xdot'])
    """
    p = MothParams() if params is None else params
    if not isinstance(p, MothParams):
        raise TypeError(f"build_model: params must be a MothParams, got {type(p).__name__}")
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    xdot = equations(p, x, u)
    rhs = ca.Function("moth_rhs", [x, u], [xdot], ["x", "u"], ["xdot"])
    jac = ca.Function("moth_jac", [x, u], [ca.jacobian(xdot, x), ca.jacobian(xdot, u)],
                      ["x", "u"], ["df_dx", "df_du"])
    return MothModel(params=p, x=x, u=u, xdot=xdot, rhs=rhs, jac=jac)
