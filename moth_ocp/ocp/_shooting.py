"""Fast inverse solves by single shooting on the compiled integrator (Gauss-Newton/Levenberg-Marquardt).

The inverse problem has 3 unknowns and 4 equations: the final position (x, y, theta, phi) as a
function of the force vector and torque w = (Fx / F_max, Fy / F_max, tau / tau_max).  Each
iteration integrates, in one call of the compiled Rodas4 kernel (``integrate/_rosenbrock.py``),
the trial point and three forward-difference neighbours of every active problem side by side in
the kernel's SIMD lanes, then takes a projected Levenberg-Marquardt step (the force vector stays in
the disk F_min <= |(Fx, Fy)| <= F_max and tau in its interval).  The integrator tolerance follows
the residual: loose while far away, tight (``tight_rtol``) in the last iterations, so that the
reported residual is that of an integration accurate to about 1e-9 cm / rad.  The tight iterations
integrate the trial point alone and keep the Jacobian of the last loose iterate (chord steps: the
point is within ``switch_residual`` of the solution, where that Jacobian is accurate enough for the
one or two steps left).  A tight lane costs about 4.4 loose ones (rtol 1e-9 against 1e-7), so the
three difference lanes there were about a third of the work on dataset targets (1,000 rows of a
fresh dataset: 0.71 -> 0.48 ms CPU per problem, the same iterations, controls equal to 7e-10).

Problems this does not solve to ``residual_tol`` (unreachable targets, stalls, limits) are handed
back unsolved; :func:`moth_ocp.solve_inverse` then runs the Ipopt collocation solver on them,
which also gives the constrained least-squares answer for unreachable targets.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..integrate import Status, fast_integrate
from ..model import NX, POSITION_INDEX, MothParams

__all__ = ["ShootingSettings", "ShootingResult", "shooting_solve", "position_sensitivity"]

POS_IDX = list(POSITION_INDEX)


@dataclass(frozen=True)
class ShootingSettings:
    """Settings of the shooting solver.

    residual_fraction: the shooting solver aims at this fraction of the caller's residual
        tolerance, so that the residual re-measured with the CVODES reference stays below it.
    loose_rtol, tight_rtol: integrator tolerances far from / near the solution (switch when the
        residual falls below ``switch_residual``).
    fd_step: forward-difference step in the scaled variables.
    max_iter: iterations (kernel calls) per problem at most.
    lm_init: initial Levenberg-Marquardt damping (relative to diag(J^T J)).
    tight_rtol_per_tol: the tight integrator tolerance is max(tight_rtol, tight_rtol_per_tol *
        residual_tol) (at most 1e-8): at residual_tol 1e-6 (dataset targets) 1e-9, about 30 %
        cheaper than 1e-10 and the reference-measured residual is the same to 1e-10 (measured).
    accept_fraction: a problem whose tight-tolerance residual is at most this fraction of the
        caller's tolerance is accepted as soon as the iteration stops making progress (an accepted
        step that less than halves the cost, or a rejected step).  Targets computed by the fast
        integrator lie 1e-8 - 1e-6 off the reachable set (4 equations, 3 unknowns), so the
        least-squares residual of such a target has a floor; without this rule the problems whose
        floor is between ``residual_fraction`` and 1 times the tolerance stall to ``lam > 1e8``
        (about 30 iterations) and then go to Ipopt (0.4 % of dataset rows at 1e-6).  The tight
        integration is accurate to about 1e-9, so the reference re-measurement stays below the
        tolerance.
    """

    residual_fraction: float = 0.3
    loose_rtol: float = 1e-7
    tight_rtol: float = 1e-10
    switch_residual: float = 1e-3
    fd_step: float = 1e-6
    max_iter: int = 40
    lm_init: float = 1e-8
    accept_fraction: float = 0.9
    tight_rtol_per_tol: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("residual_fraction", "loose_rtol", "tight_rtol", "switch_residual", "fd_step",
                     "lm_init", "accept_fraction", "tight_rtol_per_tol"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"ShootingSettings.{name} must be a positive number, got {v!r}")
        if not isinstance(self.max_iter, int) or self.max_iter < 1:
            raise ValueError(f"ShootingSettings.max_iter must be a positive integer, got {self.max_iter!r}")


def _project(w: np.ndarray, flo: float) -> np.ndarray:
    """Onto flo <= |(w0, w1)| <= 1, -1 <= w2 <= 1 (rows of w, scaled variables)."""
    w = w.copy()
    nrm = np.hypot(w[:, 0], w[:, 1])
    big = nrm > 1.0
    w[big, :2] /= nrm[big, None]
    if flo > 0:
        small = nrm < flo
        zero = small & (nrm == 0)
        w[zero, 0], w[zero, 1] = flo, 0.0
        rest = small & ~zero
        w[rest, :2] *= (flo / nrm[rest])[:, None]
    w[:, 2] = np.clip(w[:, 2], -1.0, 1.0)
    return w


def _controls(w: np.ndarray, fmax: float, tau_c: float, tau_h: float) -> np.ndarray:
    F = fmax * np.hypot(w[:, 0], w[:, 1])
    alpha = np.mod(np.arctan2(w[:, 1], w[:, 0]), 2 * np.pi)
    return np.stack([F, alpha, tau_c + tau_h * w[:, 2]], axis=1)


class ShootingResult(NamedTuple):
    """What :func:`shooting_solve` returns for N problems."""

    controls: np.ndarray  # (N, 3) F [g cm/s^2], alpha [rad], tau [g cm^2/s^2]
    xf: np.ndarray  # (N, 8) final states
    residual: np.ndarray  # (N,) max |pos(T) - target| (cm / rad)
    solved: np.ndarray  # (N,) bool
    iterations: np.ndarray  # (N,) int
    jac: np.ndarray  # (N, 4, 3) d pos / d w at the last loose-tolerance iterate (see the module doc)
    time: np.ndarray  # (N,) s, amortised


def shooting_solve(X0: np.ndarray, TG: np.ndarray, W0: np.ndarray, *, params: MothParams,
                   F_bounds: tuple[float, float], tau_bounds: tuple[float, float], horizon: float,
                   residual_tol: float = 1e-8, settings: ShootingSettings | None = None,
                   threads: int = 1) -> ShootingResult:
    """Solve N problems at once.

    Args:
        X0: (N, 8) initial states; TG: (N, 4) targets (x_f, y_f, theta_f, phi_f);
        W0: (N, 3) initial (Fx, Fy, tau) in physical units (g cm/s^2, g cm^2/s^2).
        F_bounds, tau_bounds: (low, high) of |F| and tau.
        residual_tol: solved when max |pos(T) - target| <= residual_fraction * residual_tol (cm / rad).

    Returns a :class:`ShootingResult` of (N,) / (N, k) arrays.
    """
    s = ShootingSettings() if settings is None else settings
    goal = s.residual_fraction * float(residual_tol)
    accept = s.accept_fraction * float(residual_tol)
    tight_rtol = min(max(s.tight_rtol, s.tight_rtol_per_tol * float(residual_tol)), max(s.tight_rtol, 1e-8))
    n = X0.shape[0]
    fmax = float(F_bounds[1])
    flo = float(F_bounds[0]) / fmax
    tau_c = 0.5 * (tau_bounds[0] + tau_bounds[1])
    tau_h = max(0.5 * (tau_bounds[1] - tau_bounds[0]), 1e-12)
    w = _project(np.stack([W0[:, 0] / fmax, W0[:, 1] / fmax, (W0[:, 2] - tau_c) / tau_h], axis=1), flo)
    grid = np.array([horizon])
    lam = np.full(n, s.lm_init)
    resid = np.full(n, np.inf)  # max-norm residual at w
    cost = np.full(n, np.inf)  # 0.5 |r|^2 at w
    r_at = np.zeros((n, 4))
    jac = np.zeros((n, 4, 3))
    xf = np.full((n, NX), np.nan)
    have_jac = np.zeros(n, dtype=bool)
    tight_eval = np.zeros(n, dtype=bool)  # the accepted point was integrated at tight_rtol
    solved = np.zeros(n, dtype=bool)
    iters = np.zeros(n, dtype=np.int64)
    spent = np.zeros(n)
    active = np.ones(n, dtype=bool)
    trial = w.copy()
    slow = np.zeros(n, dtype=bool)  # the last iteration did not halve the cost
    steps_of_lane = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    for _ in range(s.max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        tight = resid[idx] <= s.switch_residual
        # loose: the trial point and its three difference neighbours (a fresh Jacobian); tight: the
        # trial point alone, the Jacobian of the last loose iterate is kept (chord steps)
        for group, rtol, lanes in ((idx[~tight], s.loose_rtol, 4), (idx[tight], tight_rtol, 1)):
            if group.size == 0:
                continue
            t0 = time.perf_counter()
            m = group.size
            # lanes: trial point, then +fd_step along each scaled variable (inward at the bounds)
            sign = np.ones((m, 3))
            if lanes > 1:
                nrm = np.hypot(trial[group, 0], trial[group, 1])
                sign[nrm > 1.0 - 2 * s.fd_step, :2] = -1.0
                sign[trial[group, 2] > 1.0 - 2 * s.fd_step, 2] = -1.0
            pts = trial[group][:, None, :] + s.fd_step * steps_of_lane[None, :lanes] * sign[:, None, :]
            U = _controls(pts.reshape(-1, 3), fmax, tau_c, tau_h)
            x0 = np.repeat(X0[group], lanes, axis=0)
            xs, st, _ = fast_integrate(x0, U, params, grid, rtol=rtol, atol=rtol, fallback=False,
                                       workers=threads)
            out = xs[:, -1, :].reshape(m, lanes, NX)
            ok = (st.reshape(m, lanes) != Status.FAILED).all(axis=1)
            pos = out[:, :, POS_IDX]  # (m, lanes, 4)
            r = pos[:, 0, :] - TG[group]
            c_new = np.where(ok, 0.5 * np.sum(r**2, axis=1), np.inf)
            if rtol == tight_rtol:
                # first tight call after loose ones: the loose cost is not comparable, re-baseline
                cost[group[~tight_eval[group]]] = np.inf
            better = c_new < cost[group]
            slow[group] = ~(c_new < 0.5 * cost[group])
            acc = group[better]
            w[acc] = trial[acc]
            cost[acc] = c_new[better]
            resid[acc] = np.max(np.abs(r[better]), axis=1)
            r_at[acc] = r[better]
            if lanes > 1:
                J = (pos[:, 1:, :] - pos[:, :1, :]).transpose(0, 2, 1) / (s.fd_step * sign[:, None, :])
                jac[acc] = J[better]
                have_jac[acc] = True
            xf[acc] = out[better, 0, :]
            tight_eval[acc] = rtol == tight_rtol
            lam[acc] = np.maximum(lam[acc] / 10.0, 1e-12)
            lam[group[~better]] *= 10.0
            iters[group] += 1
            spent[group] += (time.perf_counter() - t0) / m
        # convergence: only a residual from a tight integration counts
        done_now = active & tight_eval & ((resid <= goal) | ((resid <= accept) & slow))
        solved[done_now] = True
        active[done_now] = False
        stalled = active & (lam > 1e8)
        active[stalled] = False
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        # projected Levenberg-Marquardt step from the accepted point
        Jg, rg = jac[idx], r_at[idx]
        JtJ = np.einsum("nki,nkj->nij", Jg, Jg)
        g = np.einsum("nki,nk->ni", Jg, rg)
        D = np.einsum("nii->ni", JtJ) + 1e-300
        A = JtJ + lam[idx, None, None] * np.einsum("ni,ij->nij", D, np.eye(3))
        try:
            step = -np.linalg.solve(A, g[..., None])[..., 0]
        except np.linalg.LinAlgError:
            step = -g / D
        trial[idx] = _project(w[idx] + step, flo)
    controls = _controls(w, fmax, tau_c, tau_h)
    return ShootingResult(controls=controls, xf=xf, residual=resid, solved=solved & have_jac,
                          iterations=iters, jac=jac, time=spent)


def position_sensitivity(x0: np.ndarray, v: np.ndarray, scale: np.ndarray, params: MothParams,
                         horizon: float, *, rtol: float = 1e-10, step: float = 1e-6) -> np.ndarray:
    """d (x, y, theta, phi)(T) / d (v / scale) as (4, 3), by forward differences in four lanes.

    x0 (8,); v (3,) = (Fx, Fy, tau) in g cm/s^2 and g cm^2/s^2; scale (3,) their units.
    """
    pts = v[None, :] + step * np.vstack([np.zeros(3), np.diag(scale)])  # (4, 3)
    U = np.stack([np.hypot(pts[:, 0], pts[:, 1]), np.arctan2(pts[:, 1], pts[:, 0]), pts[:, 2]], axis=1)
    xs, _, _ = fast_integrate(np.repeat(x0[None, :], 4, axis=0), U, params, np.array([horizon]),
                              rtol=rtol, atol=rtol, fallback=True, workers=1)
    pos = xs[:, -1, POS_IDX]
    return ((pos[1:] - pos[0]) / step).T
