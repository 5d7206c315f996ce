"""Inverse control: the constant (F, alpha, tau) that take the moth from x0 to a final position.

Problem (one wing stroke, T = params.dt = 0.02 s)::

    minimise_{Fx, Fy, tau}   1/2 sum_i ((pos_i(T) - target_i) / s_pos)^2
                           + 1/2 sum_j w_j (vel_j(T) - vtarget_j)^2            (optional)
    subject to               x' = f(x, u), x(0) = x0                           (build_model)
                             F_min^2 <= Fx^2 + Fy^2 <= F_max^2,  tau_min <= tau <= tau_max

with pos = (x, y, theta, phi) and vel = (xdot, ydot, thetadot, phidot).  The force is optimised as
the vector (Fx, Fy) = F (cos alpha, sin alpha) (the networks' variables): this removes the
periodicity of alpha and the singularity of (F, alpha) at F = 0.  The model's right-hand side is
affine in that force vector (M(q) q'' = -h with h affine in F cos(alpha + theta),
F sin(alpha + theta), F sin(alpha) and tau), so f(x; Fx, Fy, tau) is obtained from the one
symbolic model evaluated at three fixed force directions; no second copy of the equations exists.

Transcription: direct collocation with the 3-stage Radau IIA method (order 5, stage order 3,
L-stable) on a graded mesh -- short steps first for the fast initial transient of the relative
angular velocity (the spring-damper, eigenvalues up to 6.5e4 1/s), then uniform steps.  All stage
states are NLP variables; Ipopt solves the NLP with exact first and second derivatives (CasADi SX).
The initial stage states come from the fast integrator (adaptive Rodas4, ``integrate/_rosenbrock.py``)
sampled on the mesh with the initial-guess controls, so Ipopt starts nearly feasible.

By default every problem is first given to the shooting solver (``ocp/_shooting.py``:
projected Levenberg-Marquardt over the 3 controls, each iteration one call of the compiled Rodas4
kernel with forward-difference neighbours in its SIMD lanes, the last, tight-tolerance ones with
the trial point alone; a few milliseconds per problem).
What it does not solve to tolerance (unreachable targets, stalls) goes on to the Ipopt
collocation NLP below, warm-started from the shooting's best point; ``method="collocation"``
uses Ipopt alone.

With the default mesh (69 steps) the transcription agrees with the CVODES reference to a few 1e-9
cm / rad in the final position on the reference trajectories.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .._util import as_batch, as_rectangular, interruptible, per_thread, spawn_context
from ..integrate import FAST_RTOL, fast_integrate, simulate
from ..model import NU, NX, POSITION_INDEX, STATE_NAMES, VELOCITY_INDEX, MothParams
from ._collocation import NLP_STATE_SCALE, RADAU_C, force_vector_rhs, radau_equations, radau_mesh
from ._shooting import ShootingSettings, position_sensitivity, shooting_solve

# Targets made by the fast integrator carry its error: final positions up to about 6 x rtol cm off
# the exact ones (measured: 3.0e-6 cm at rtol 5e-7 on 20 000 fresh rows, seed 9003), so four
# target coordinates are only consistent with three controls to that precision.  On those rows
# the least-squares residual reached 1.3e-6 (0.92e-6 - 1.26e-6 on the 5 of 20 000 that then left
# the fast path at a threshold of 1e-6); 6 x rtol leaves a margin of about 2.4x.
FAST_TARGET_RESIDUAL_PER_RTOL = 6.0


def fast_target_residual_tol(rtol: float | None = None) -> float:
    """The inverse's success threshold (``InverseSettings.residual_tol``, cm / rad) for targets made
    by the fast integrator at ``rtol`` (default ``integrate.FAST_RTOL``, 5e-7: 3e-6 cm), i.e.
    ``FAST_TARGET_RESIDUAL_PER_RTOL * rtol``: the precision such targets have.  Exact targets
    (``method="reference"``) take the default 1e-8."""
    r = FAST_RTOL if rtol is None else float(rtol)
    if not (r > 0 and math.isfinite(r)):
        raise ValueError(f"rtol must be positive and finite, got {rtol!r}")
    return FAST_TARGET_RESIDUAL_PER_RTOL * r


def target_residual_tol(made_by: str | None, rtol: float | None = None) -> float:
    """The success threshold (cm / rad) for targets made by ``made_by`` (a dataset's ``method``
    attribute): :func:`fast_target_residual_tol` of its ``rtol`` for "fast", else the exact
    targets' default ``InverseSettings.residual_tol`` (1e-8)."""
    return fast_target_residual_tol(rtol) if made_by == "fast" else InverseSettings.residual_tol


__all__ = ["FAST_TARGET_RESIDUAL_PER_RTOL", "fast_target_residual_tol", "target_residual_tol",
           "InverseBounds", "InverseSettings", "InverseResult", "solve_inverse", "TARGET_NAMES"]

POS_IDX = POSITION_INDEX  # x, y, theta, phi
VEL_IDX = VELOCITY_INDEX  # xdot, ydot, thetadot, phidot
TARGET_NAMES = ("x_f", "y_f", "theta_f", "phi_f")

SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
SHOOTING_STATUS = "Shooting_Converged"  # status of problems solved by the shooting solver


class RowSolution(NamedTuple):
    """One problem's solution, as a solver returns it (assembled into :class:`InverseResult`)."""

    controls: np.ndarray  # (3,) F [g cm/s^2], alpha [rad], tau [g cm^2/s^2]
    xf: np.ndarray  # (8,) final state of the transcription or the kernel
    residual: float  # max |position - target| (cm / rad)
    status: str  # Ipopt's return status or SHOOTING_STATUS
    success: bool
    outcome: str  # "solved", "unreachable" or "failed"
    iterations: int
    starts: int
    solve_time: float  # s
    unique: bool
    cond: float


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class InverseBounds:
    """Control bounds.  F in g cm/s^2 (magnitude; alpha is free), tau in g cm^2/s^2."""

    F: tuple[float, float] = (0.0, 44300.0)
    tau: tuple[float, float] = (-1e5, 1e5)

    def __post_init__(self) -> None:
        for name in ("F", "tau"):
            v = getattr(self, name)
            try:
                lo, hi = float(v[0]), float(v[1])
                if len(v) != 2:
                    raise TypeError
            except (TypeError, ValueError, IndexError):
                raise TypeError(f"InverseBounds.{name} must be a (low, high) pair, got {v!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
                raise ValueError(f"InverseBounds.{name} must be finite with low <= high, got {(lo, hi)!r}")
            object.__setattr__(self, name, (lo, hi))
        if self.F[0] < 0.0:
            raise ValueError(f"InverseBounds.F: a force magnitude cannot be negative, got {self.F!r}")
        if self.F[1] <= 0.0:
            raise ValueError(f"InverseBounds.F: the upper bound must be > 0, got {self.F!r}")


@dataclass(frozen=True)
class InverseSettings:
    """Transcription and solver settings.

    method: "shooting" (default: Gauss-Newton single shooting on the compiled Rodas4 kernel,
        ``ocp/_shooting.py``, milliseconds per problem; problems it does not solve go on to
        the Ipopt collocation solver) or "collocation" (Ipopt only).  Velocity targets always use
        the collocation solver.
    shooting: :class:`~moth_ocp.ocp.ShootingSettings` of the shooting solver.
    h0, growth, hmax: graded Radau mesh (s): first step, growth factor, largest step.
    position_scale: residual unit in the objective (cm or rad); only scales the NLP.
    residual_tol: success threshold on max |pos(T) - target| (cm / rad), transcription value.
    tol, acceptable_tol, max_iter, mu_init: Ipopt options.
    starts: how many initial guesses to try at most (the user's guess first, then built-in ones).
    rank_tol: relative singular-value threshold of the scaled 4x3 sensitivity for uniqueness.
    F_zero_tol: F / F_max below which alpha is undetermined (solution reported non-unique).
    time_budget: wall-clock seconds the Ipopt fallback may spend on one problem over all its starts
        (Ipopt's ``max_wall_time`` per start, and no further start once spent); the best point so
        far is returned (typically ``unreachable`` for a far target).  ``None``: no budget.
    """

    method: str = "shooting"
    shooting: ShootingSettings = field(default_factory=ShootingSettings)
    h0: float = 1e-6
    growth: float = 1.6
    hmax: float = 3.5e-4
    position_scale: float = 1e-3
    residual_tol: float = 1e-8
    tol: float = 1e-14
    acceptable_tol: float = 1e-10
    max_iter: int = 60
    mu_init: float = 0.1
    starts: int = 6
    rank_tol: float = 1e-7
    F_zero_tol: float = 1e-9
    time_budget: float | None = 1.0

    def __post_init__(self) -> None:
        v = self.time_budget
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))
                              or not math.isfinite(v) or v <= 0):
            raise ValueError(f"InverseSettings.time_budget must be None or a positive number, got {v!r}")
        if self.method not in ("shooting", "collocation"):
            raise ValueError("InverseSettings.method must be 'shooting' or 'collocation', "
                             f"got {self.method!r}")
        if not isinstance(self.shooting, ShootingSettings):
            raise TypeError("InverseSettings.shooting must be a ShootingSettings")
        for name in ("h0", "growth", "hmax", "position_scale", "residual_tol", "tol", "acceptable_tol",
                     "mu_init", "rank_tol", "F_zero_tol", "time_budget"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"InverseSettings.{name} must be a positive number, got {v!r}")
        if self.growth < 1.0:
            raise ValueError(f"InverseSettings.growth must be >= 1, got {self.growth!r}")
        if self.h0 > self.hmax:
            raise ValueError(f"InverseSettings.h0 ({self.h0}) must not exceed hmax ({self.hmax})")
        for name in ("max_iter", "starts"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"InverseSettings.{name} must be a positive integer, got {v!r}")


@dataclass(frozen=True)
class InverseResult:
    """Per-problem results of :func:`solve_inverse` (N rows; a single problem gives N = 1).

    controls: (N, 3) (F [g cm/s^2], alpha [rad] in [0, 2 pi), tau [g cm^2/s^2]).
    final_state: (N, 8) state at T from the transcription (or the reference when verify=True).
    residual: (N,) max |pos(T) - target| over (x, y, theta, phi), cm / rad.
    status: (N,) "Shooting_Converged" for problems the shooting solver solved, else the Ipopt
        return status string of the accepted collocation start.
    success: (N,) converged and residual <= residual_tol.
    outcome: (N,) "solved", "unreachable" (residual above tolerance: the best least-squares
        controls found, from a feasible point of the NLP, e.g. a target too far to reach in one
        stroke) or "failed" (no start gave a feasible point).
    iterations: (N,) shooting iterations (kernel calls) plus Ipopt iterations over the starts tried.
    starts: (N,) number of starts tried.
    solve_time: (N,) wall time per problem, s.
    unique: (N,) the solution is locally unique: F above F_zero_tol * F_max (else alpha is
        arbitrary) and the 4x3 sensitivity of the final position to (Fx, Fy, tau) has full rank.
    cond: (N,) condition number of that scaled sensitivity.
    """

    controls: np.ndarray
    final_state: np.ndarray
    residual: np.ndarray
    status: np.ndarray
    success: np.ndarray
    outcome: np.ndarray
    iterations: np.ndarray
    starts: np.ndarray
    solve_time: np.ndarray
    unique: np.ndarray
    cond: np.ndarray
    info: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.controls.shape[0])


# ----------------------------------------------------------------------------------------------
class _InverseSolver:
    """One Ipopt instance and its helpers (not thread-safe: one per thread)."""

    def __init__(self, params: MothParams, bounds: InverseBounds, settings: InverseSettings,
                 horizon: float):
        self.params, self.bounds, self.settings = params, bounds, settings
        s = settings
        self.steps = radau_mesh(horizon, s.h0, s.growth, s.hmax)
        n = len(self.steps)
        self.n = n
        fmax = bounds.F[1]
        tmax = max(abs(bounds.tau[0]), abs(bounds.tau[1]), 1.0)
        self.vscale = np.array([fmax, fmax, tmax])
        f = force_vector_rhs(params)

        w = ca.SX.sym("w", NU)  # scaled (Fx, Fy, tau)
        S = ca.SX.sym("S", NX, 3 * n)  # stage states, (x - x0) / NLP_STATE_SCALE
        x0 = ca.SX.sym("x0", NX)
        target = ca.SX.sym("target", 4)
        vtarget = ca.SX.sym("vtarget", 4)
        vweight = ca.SX.sym("vweight", 4)
        v = w * self.vscale

        # Collocation equations, one block per step: Z_i = X_k + h sum_j a_ij f(Z_j), X_{k+1} = Z_3.
        g, xk, _ = radau_equations(f, x0, S, 0, x0, self.steps, v, float(self.steps.max()))
        # Force-magnitude constraint (F^2 in units of F_max^2).
        g_force = ca.sumsqr(w[:2])
        pos = xk[list(POS_IDX)]
        vel = xk[list(VEL_IDX)]
        obj = 0.5 * ca.sumsqr((pos - target) / s.position_scale) \
            + 0.5 * ca.dot(vweight, (vel - vtarget) ** 2)
        nlp = {"x": ca.vertcat(w, ca.vec(S)), "p": ca.vertcat(x0, target, vtarget, vweight),
               "f": obj, "g": ca.vertcat(*g, g_force)}
        opts: dict[str, Any] = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                                "ipopt.tol": s.tol, "ipopt.acceptable_tol": s.acceptable_tol,
                                "ipopt.acceptable_iter": 3, "ipopt.max_iter": s.max_iter,
                                "ipopt.mu_init": s.mu_init, "ipopt.mu_strategy": "adaptive",
                                "calc_lam_p": False, "error_on_fail": False}
        if s.time_budget is not None:
            opts["ipopt.max_wall_time"] = float(s.time_budget)
        self.nlp = ca.nlpsol("moth_inverse", "ipopt", nlp, opts)
        self.final = ca.Function("moth_inverse_final", [nlp["x"], x0], [xk], ["w", "x0"], ["xf"])
        self.ng = 24 * n + 1
        self.lbg = np.zeros(self.ng)
        self.ubg = np.zeros(self.ng)
        self.lbg[-1] = (bounds.F[0] / fmax) ** 2
        self.ubg[-1] = 1.0
        self.lbx = np.full(NU + 24 * n, -np.inf)
        self.ubx = np.full(NU + 24 * n, np.inf)
        self.lbx[:3] = [-1.0, -1.0, bounds.tau[0] / tmax]
        self.ubx[:3] = [1.0, 1.0, bounds.tau[1] / tmax]
        # Initial guess of the stage states: the fast integrator on the mesh, interpolated to stages.
        self.t_mesh = np.concatenate([[0.0], np.cumsum(self.steps)])
        self.t_stage = np.concatenate([self.t_mesh[k] + RADAU_C * h for k, h in enumerate(self.steps)])

    def sens(self, x0: np.ndarray, w: np.ndarray) -> np.ndarray:
        """d pos(T) / d w (4, 3) at scaled controls w, for the rank test (fast integrator)."""
        return position_sensitivity(x0, w * self.vscale, self.vscale, self.params, float(self.t_mesh[-1]))

    def guesses(self, x0: np.ndarray, guess_v: np.ndarray | None) -> list[np.ndarray]:
        """Initial scaled force vectors / torques: the user's, gravity-cancelling, four directions."""
        p = self.params
        out: list[np.ndarray] = []
        if guess_v is not None:
            out.append(guess_v / self.vscale)
        weight = (p.m1 + p.m2) * p.g
        fmax = self.bounds.F[1]
        tau_mid = 0.5 * (self.bounds.tau[0] + self.bounds.tau[1])
        th = x0[4]
        for world_angle, mag in ((math.pi / 2, weight), (0.0, 0.5 * fmax), (math.pi / 2, 0.5 * fmax),
                                 (math.pi, 0.5 * fmax), (1.5 * math.pi, 0.5 * fmax)):
            alpha = world_angle - th
            mag = min(max(mag, self.bounds.F[0]), fmax)
            out.append(np.array([mag * math.cos(alpha), mag * math.sin(alpha), tau_mid]) / self.vscale)
        cleaned = []
        for g in out:
            g = g.copy()
            nrm = math.hypot(g[0], g[1])
            lo = self.bounds.F[0] / fmax
            if nrm > 1.0:
                g[:2] /= nrm
            elif nrm < lo:
                g[:2] = (lo, 0.0) if nrm == 0 else g[:2] * lo / nrm
            g[2] = min(max(g[2], self.lbx[2]), self.ubx[2])
            cleaned.append(g)
        return cleaned

    def initial_states(self, x0: np.ndarray, w: np.ndarray) -> np.ndarray:
        v = w * self.vscale
        u = np.array([[math.hypot(v[0], v[1]), math.atan2(v[1], v[0]), v[2]]])
        traj, _, _ = fast_integrate(x0[None, :], u, self.params, self.t_mesh[1:], workers=1)
        xs = np.vstack([x0[None, :], traj[0]]).T  # (8, n+1)
        if not np.all(np.isfinite(xs)):
            xs = np.repeat(x0[:, None], self.n + 1, axis=1)
        st = np.empty((NX, 3 * self.n))
        for i in range(NX):
            st[i] = np.interp(self.t_stage, self.t_mesh, xs[i])
        return ((st - x0[:, None]) / NLP_STATE_SCALE[:, None]).T.ravel()

    def solve(self, x0, target, vtarget, vweight, guess_v):
        t0 = time.perf_counter()
        s = self.settings
        p = np.concatenate([x0, target, vtarget, vweight])
        best = None
        iters = 0
        tried = 0
        for w0 in self.guesses(x0, guess_v)[: s.starts]:
            tried += 1
            with interruptible():  # Ipopt turns a Ctrl-C into a failed solve: raise it afterwards
                res = self.nlp(x0=np.concatenate([w0, self.initial_states(x0, w0)]), p=p, lbx=self.lbx,
                               ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
            st = self.nlp.stats()
            iters += int(st.get("iter_count", 0))
            wsol = np.array(res["x"]).ravel()
            xf = np.array(self.final(wsol, x0)).ravel()
            resid = float(np.max(np.abs(xf[list(POS_IDX)] - target)))
            status = st.get("return_status", "unknown")
            finite = bool(np.all(np.isfinite(wsol))) and bool(np.all(np.isfinite(xf)))
            converged = status in SUCCESS_STATUSES and finite
            obj = float(res["f"]) if np.isfinite(float(res["f"])) else np.inf
            g = np.array(res["g"]).ravel()
            feas = float(np.max(np.abs(g[:-1]))) if finite and np.all(np.isfinite(g)) else np.inf
            # a feasible point (the dynamics hold) is a valid least-squares answer even when Ipopt
            # stopped at its iteration limit: a far target is "unreachable", not "failed"
            feasible = finite and feas < 1e-6 and self.lbg[-1] - 1e-9 <= g[-1] <= self.ubg[-1] + 1e-9
            cand = (converged and feasible, feasible, -obj, wsol, xf, resid, status)
            if best is None or cand[:3] > best[:3]:
                best = cand
            if converged and resid <= s.residual_tol:
                break
            if s.time_budget is not None and time.perf_counter() - t0 >= s.time_budget:
                break  # the time budget is spent: report the best point found
        converged, feasible, _, wsol, xf, resid, status = best
        if not (converged or feasible) and np.all(np.isfinite(wsol[:3])):
            # Ipopt stopped (iteration limit) short of a feasible point, as for a target far out of
            # reach: the best controls found are the answer; their residual is measured by the
            # integrator, so it is the residual they actually achieve
            v = wsol[:3] * self.vscale
            u = np.array([[math.hypot(v[0], v[1]), math.atan2(v[1], v[0]), v[2]]])
            sim = simulate(x0[None, :], u, params=self.params, horizon=float(self.t_mesh[-1]), workers=1)
            if bool(np.all(sim.ok)) and np.all(np.isfinite(sim.xf)):
                xf = np.asarray(sim.xf[0], dtype=np.float64)
                resid = float(np.max(np.abs(xf[list(POS_IDX)] - target)))
                feasible = True
        wv = wsol[:3]
        v = wv * self.vscale
        F = math.hypot(v[0], v[1])
        alpha = math.atan2(v[1], v[0]) % (2.0 * math.pi)
        success = bool(converged and resid <= s.residual_tol)
        outcome = "solved" if success else ("unreachable" if converged or feasible else "failed")
        jac = self.sens(x0, wv)
        sv = np.linalg.svd(jac / np.array([1.0, 1.0, 1.0, 1.0])[:, None], compute_uv=False)
        cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else np.inf
        unique = bool(F > s.F_zero_tol * self.bounds.F[1] and np.isfinite(cond) and 1.0 / cond > s.rank_tol)
        return RowSolution(np.array([F, alpha, v[2]]), xf, resid, status, success, outcome, iters, tried,
                           time.perf_counter() - t0, unique, cond)


def _solver_for(params, bounds, settings, horizon) -> _InverseSolver:
    return per_thread(_InverseSolver, params, bounds, settings, horizon)


def _as_batch(name: str, a: ArrayLike, ncol: int, n: int | None,
              colnames: Sequence[str] | None) -> np.ndarray:
    """One row (ncol,) or a batch (N, ncol) as float64 (N, ncol); with n, N must equal x0's rows.
    A ragged nested list is an error naming the argument and the first row of another length."""
    arr = a if isinstance(a, np.ndarray) else as_rectangular(name, a)
    return as_batch(arr, name, ncol, columns=colnames, allow_1d=True, n_rows=n)


def _gravity_guess(p: MothParams, b: InverseBounds, X0: np.ndarray) -> np.ndarray:
    """(N, 3) (Fx, Fy, tau): a force that cancels the weight, mid-range torque."""
    weight = min(max((p.m1 + p.m2) * p.g, b.F[0]), b.F[1])
    alpha = np.pi / 2 - X0[:, 4]
    tau = np.full(len(X0), 0.5 * (b.tau[0] + b.tau[1]))
    return np.stack([weight * np.cos(alpha), weight * np.sin(alpha), tau], axis=1)


def _solve_rows(jobs, rows: list[int]) -> list[RowSolution]:
    """Solve the given rows in this process (one Ipopt instance per thread)."""
    p, b, s, T, X0, TG, VT, VW, G = jobs
    solver = _solver_for(p, b, s, T)
    return [solver.solve(X0[i], TG[i], VT[i], VW, None if G is None else G[i]) for i in rows]


def solve_inverse(x0: ArrayLike, target: ArrayLike, *, params: MothParams | None = None,
                  bounds: InverseBounds | None = None, settings: InverseSettings | None = None,
                  initial_guess: ArrayLike | None = None, velocity_target: ArrayLike | None = None,
                  velocity_weights: ArrayLike | None = None,
                  horizon: float | None = None, verify: bool = False,
                  workers: int | None = None) -> InverseResult:
    """Constant controls that take x0 to the target position after one stroke.

    Args:
        x0: (8,) or (N, 8) initial states, STATE_NAMES order, CGS units.
        target: (4,) or (N, 4) final (x_f [cm], y_f [cm], theta_f [rad], phi_f [rad]).  Angles are
            absolute (not reduced modulo 2 pi).
        params: model parameters (default Table S1).
        bounds: :class:`InverseBounds` (default F in [0, 44300], tau in [-1e5, 1e5]).
        settings: :class:`InverseSettings`.
        initial_guess: optional (3,) or (N, 3) controls (F, alpha, tau) tried first (warm start,
            e.g. a network's prediction).
        velocity_target: optional (4,) or (N, 4) final (xdot, ydot, thetadot, phidot).
        velocity_weights: (4,) non-negative weights of the squared velocity errors (default 0;
            the position terms weigh (1 / position_scale)^2 = 1e6 per cm^2 or rad^2).
        horizon: s (default params.dt = 0.02).
        verify: recompute the final state and residual with the CVODES reference integrator.
        workers: processes for a batch (default all cores); each owns its Ipopt instance
            (Ipopt's MUMPS is not thread-safe, so threads are not used).

    Returns:
        :class:`InverseResult`; rows are independent of the batch composition and of ``workers``.

    A target is only reachable to the precision it was computed with: final states from the fast
    integrator (rtol 5e-7) lie up to a few 1e-6 cm off the exact reachable set, so with the
    default ``residual_tol`` = 1e-8 such targets come back "unreachable" (best least-squares
    controls, correct to about 1e-6).  Pass
    ``settings=InverseSettings(residual_tol=fast_target_residual_tol())`` (3e-6) for them, or
    generate the targets with ``method="reference"``.

    Raises:
        ValueError: wrong shapes or non-finite inputs (naming the argument, row and column).
    """
    p = MothParams() if params is None else params
    if not isinstance(p, MothParams):
        raise TypeError(f"solve_inverse: params must be a MothParams, got {type(p).__name__}")
    b = InverseBounds() if bounds is None else bounds
    if not isinstance(b, InverseBounds):
        raise TypeError(f"solve_inverse: bounds must be an InverseBounds, got {type(b).__name__}")
    s = InverseSettings() if settings is None else settings
    if not isinstance(s, InverseSettings):
        raise TypeError(f"solve_inverse: settings must be an InverseSettings, got {type(s).__name__}")
    X0 = _as_batch("x0", x0, NX, None, STATE_NAMES)
    n = X0.shape[0]
    if n == 0:
        raise ValueError("x0: empty batch (0 rows); give at least one problem (x0 (N, 8), target (N, 4))")
    TG = _as_batch("target", target, 4, n, TARGET_NAMES)
    VT = np.zeros((n, 4)) if velocity_target is None else _as_batch(
        "velocity_target", velocity_target, 4, n, ("xdot_f", "ydot_f", "thetadot_f", "phidot_f"))
    if velocity_weights is None:
        VW = np.zeros(4)
    else:
        VW = np.asarray(velocity_weights, dtype=np.float64).ravel()
        if VW.shape != (4,) or not np.all(np.isfinite(VW)) or np.any(VW < 0):
            raise ValueError("velocity_weights: expected 4 finite non-negative numbers, "
                             f"got {velocity_weights!r}")
    if velocity_target is None and np.any(VW > 0):
        raise ValueError("velocity_weights given without velocity_target")
    G = None
    if initial_guess is not None:
        G = _as_batch("initial_guess", initial_guess, NU, n, ("F", "alpha", "tau"))
        G = np.stack([G[:, 0] * np.cos(G[:, 1]), G[:, 0] * np.sin(G[:, 1]), G[:, 2]], axis=1)
    T = p.dt if horizon is None else float(horizon)
    if not math.isfinite(T) or T <= 0:
        raise ValueError(f"solve_inverse: horizon must be a positive number of seconds, got {horizon!r}")

    workers = workers or min(os.cpu_count() or 1, 8)
    workers = max(1, min(int(workers), n))
    out: list = [None] * n
    use_shooting = s.method == "shooting" and not np.any(VW > 0)
    rest = np.arange(n)
    n_shooting = 0
    if use_shooting:
        W0 = G if G is not None else _gravity_guess(p, b, X0)
        sh = shooting_solve(X0, TG, W0, params=p, F_bounds=b.F, tau_bounds=b.tau, horizon=T,
                            residual_tol=s.residual_tol, settings=s.shooting, threads=workers)
        tmax = max(abs(b.tau[0]), abs(b.tau[1]), 1.0)
        for i in np.flatnonzero(sh.solved):
            # sensitivity to the scaled (Fx/F_max, Fy/F_max, tau/tau_max), as the collocation path
            jac = sh.jac[i] * np.array([1.0, 1.0, tmax / (0.5 * (b.tau[1] - b.tau[0]))])
            sv = np.linalg.svd(jac, compute_uv=False)
            cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else np.inf
            F = float(sh.controls[i, 0])
            unique = bool(F > s.F_zero_tol * b.F[1] and np.isfinite(cond) and 1.0 / cond > s.rank_tol)
            out[i] = RowSolution(sh.controls[i], sh.xf[i], float(sh.residual[i]), SHOOTING_STATUS,
                                 True, "solved", int(sh.iterations[i]), 1, float(sh.time[i]), unique,
                                 cond)
        rest = np.flatnonzero(~sh.solved)
        n_shooting = n - rest.size
        if rest.size:  # warm-start the collocation solver from the shooting's best point
            c = sh.controls[rest]
            G = np.zeros((n, 3)) if G is None else G.copy()
            G[rest] = np.stack([c[:, 0] * np.cos(c[:, 1]), c[:, 0] * np.sin(c[:, 1]), c[:, 2]], axis=1)
    if rest.size:
        jobs = (p, b, s, T, X0, TG, VT, VW, G)
        # a few leftover problems are solved here: starting processes costs seconds
        nw = max(1, min(workers, rest.size)) if rest.size >= 4 * workers else 1
        if nw > 1:
            # Processes, not threads: Ipopt's MUMPS linear solver is not thread-safe.
            from concurrent.futures import ProcessPoolExecutor

            chunks = np.array_split(rest, nw)
            with ProcessPoolExecutor(nw, mp_context=spawn_context()) as ex:
                parts = list(ex.map(_solve_rows, [jobs] * nw, [c.tolist() for c in chunks]))
            solved_rows = [row for part in parts for row in part]
        else:
            solved_rows = _solve_rows(jobs, rest.tolist())
        extra_iters = sh.iterations[rest] if use_shooting else np.zeros(rest.size, dtype=np.int64)
        extra_time = sh.time[rest] if use_shooting else np.zeros(rest.size)
        for k, i in enumerate(rest):
            row = solved_rows[k]  # the shooting's iterations and time count too
            out[i] = row._replace(iterations=row.iterations + int(extra_iters[k]),
                                  solve_time=row.solve_time + float(extra_time[k]))
    cols = RowSolution._make(zip(*out, strict=True))
    controls = np.array(cols.controls).reshape(n, 3)
    xf = np.array(cols.xf).reshape(n, NX)
    resid = np.array(cols.residual, dtype=np.float64)
    info = {"method": s.method if use_shooting or s.method == "collocation" else "collocation",
            "solved_by_shooting": int(n_shooting), "collocation_rows": int(rest.size),
            "verified": bool(verify)}
    if rest.size:
        info["mesh_steps"] = len(_solver_for(p, b, s, T).steps)
    if verify:
        ref = simulate(X0, controls, params=p, method="reference", horizon=T, workers=workers)
        xf = ref.xf
        resid = np.max(np.abs(xf[:, list(POS_IDX)] - TG), axis=1)
        resid[~ref.ok] = np.inf
    success = np.array(cols.success, dtype=bool)
    if verify:
        success &= resid <= s.residual_tol
    return InverseResult(controls=controls, final_state=xf, residual=resid,
                         status=np.array(cols.status, dtype=object), success=success,
                         outcome=np.array(cols.outcome, dtype=object),
                         iterations=np.array(cols.iterations, dtype=np.int64),
                         starts=np.array(cols.starts, dtype=np.int64),
                         solve_time=np.array(cols.solve_time, dtype=np.float64),
                         unique=np.array(cols.unique, dtype=bool), cond=np.array(cols.cond, dtype=np.float64),
                         info=info)
