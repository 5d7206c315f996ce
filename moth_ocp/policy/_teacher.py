"""A fast teacher for the policy data: the Ipopt MPC's problem solved to convergence by Gauss-Newton
SQP on the RTI controller's condensed QP (:class:`moth_ocp.control.RTIController`), warm-started
from the previous decision's shifted solution.

The RTI controller takes one SQP step per stroke (a controller, not a solver); this teacher iterates
the same step until the scaled controls move less than ``tol`` (a converged point of the same NLP:
same model, cost, bounds and force disk as :class:`moth_ocp.control.MPCController`) and falls back
to the Ipopt MPC, solved from the gravity-cancelling cold start, where the iteration does not
converge within ``max_iter`` steps or fails.  Its labels agree with the Ipopt MPC's first-stroke
controls where both find the same local minimum; ``python -m benchmarks.policy_teacher`` measures
the agreement on states the learner meets (``benchmarks/results/policy_teacher.json``).
"""

from __future__ import annotations

import math
import time

import numpy as np
from numpy.typing import ArrayLike

from ..control import MPCController, MPCSettings, PredictionModel, RTIController, RTISettings
from ..model import NU, NX
from ..ocp import NLP_STATE_SCALE

__all__ = ["SQPTeacher"]


class SQPTeacher:
    """The MPC problem solved to convergence by warm-started Gauss-Newton SQP (see the module).

    ``step(x, t, goal) -> controls (F g*cm/s^2, alpha rad, tau g*cm^2/s^2)`` for state x (8,) and
    goal (horizon, 8) at the next stroke ends, like :class:`moth_ocp.control.MPCController`; ``_w_prev``
    (scaled (Fx/F_max, Fy/F_max, tau/tau_max), (3,)) is the control applied last, which the caller
    may overwrite before a step (as the data generator does with the learner's control).
    ``last_status``: ``"sqp"`` (converged), ``"ipopt:<status>"`` (first decision or fallback);
    ``last_iterations``: SQP steps; ``fallbacks``: decisions solved by Ipopt after a failed SQP.

    tol: convergence threshold on max |step| of the scaled controls (1 = F_max or tau_max);
    max_iter: SQP steps before falling back to Ipopt.
    """

    def __init__(self, model: PredictionModel | None = None, settings: MPCSettings | None = None, *,
                 tol: float = 1e-8, max_iter: int = 60) -> None:
        if not (isinstance(tol, (int, float)) and tol > 0):
            raise ValueError(f"SQPTeacher: tol must be > 0, got {tol!r}")
        if not (isinstance(max_iter, int) and max_iter >= 1):
            raise ValueError(f"SQPTeacher: max_iter must be a positive integer, got {max_iter!r}")
        self.rti = RTIController(model, RTISettings(mpc=MPCSettings() if settings is None else settings))
        self.model = self.rti.model
        self.period = self.rti.period
        self.H = self.rti.H
        self.tol, self.max_iter = float(tol), int(max_iter)
        self._ipopt: MPCController | None = None
        self.reset()

    def reset(self) -> None:
        self.rti.reset()
        self.last_solve_time = 0.0
        self.last_status = ""
        self.last_iterations = 0
        self.fallbacks = 0

    @property
    def _w_prev(self) -> np.ndarray | None:
        return self.rti._w_prev

    @_w_prev.setter
    def _w_prev(self, w: ArrayLike) -> None:
        self.rti._w_prev = np.asarray(w, np.float64).copy()

    @property
    def first_controls_scaled(self) -> np.ndarray:
        """The current solution's first-stroke controls, scaled (3,)."""
        return np.asarray(self.rti._W[:, 0], np.float64).copy()

    def _converge(self, x: np.ndarray, goal: np.ndarray) -> bool:
        r = self.rti
        for it in range(1, self.max_iter + 1):
            W0 = r._W.copy()
            r._sqp_step(x, goal)
            assert r._S is not None and r._K is not None  # the SQP step keeps an iterate
            if not (np.all(np.isfinite(r._W)) and np.all(np.isfinite(r._S)) and np.all(np.isfinite(r._K))):
                return False
            self.last_iterations = it
            if float(np.max(np.abs(r._W - W0))) < self.tol:
                return True
        return False

    def _ipopt_solve(self, x: np.ndarray, goal: np.ndarray) -> str:
        """The Ipopt MPC at (x, goal, the previous control) from the gravity-cancelling cold start;
        its solution seeds the SQP iterate (controls, lifted stage and stroke-end states)."""
        r = self.rti
        if self._ipopt is None:
            self._ipopt = MPCController(self.model, self.rti.settings.mpc)
        m = self._ipopt
        xinit = m._cold_start(x)
        w_prev = xinit[:NU] if r._w_prev is None else r._w_prev
        res = m.solver(x0=xinit, p=np.r_[x, goal.ravel(), w_prev], lbx=m.lbx, ubx=m.ubx, lbg=m.lbg,
                       ubg=m.ubg)
        sol = np.array(res["x"]).ravel()
        status = str(m.solver.stats().get("return_status", "unknown"))
        r._cold_start(x)  # also sets r._w_prev to the cold start's: restore the real one
        r._w_prev = np.asarray(w_prev, np.float64).copy()
        if np.all(np.isfinite(sol)):
            H = self.H
            r._W = sol[: NU * H].reshape(H, NU).T.copy()
            z = (sol[NU * H:].reshape(-1, NX) * NLP_STATE_SCALE + x) / NLP_STATE_SCALE
            r._K = z.reshape(H, 3 * NX).T.copy()
            r._S = r._K[2 * NX:].copy()
        return status

    def step(self, x: ArrayLike, t: float, goal: ArrayLike) -> np.ndarray:
        t0 = time.perf_counter()
        r = self.rti
        x = np.asarray(x, np.float64)
        goal = np.asarray(goal, np.float64).reshape(self.H, -1)
        self.last_iterations = 0
        if r._S is None:
            ok = False
        else:
            w_prev = r._w_prev
            r._shift(x)
            try:
                ok = self._converge(x, goal)
            except FloatingPointError:
                ok = False
            if not ok:
                self.fallbacks += 1
            r._w_prev = w_prev
        if ok:
            self.last_status = "sqp"
        else:
            self.last_status = "ipopt:" + self._ipopt_solve(x, goal)
        r._w_prev = r._W[:, 0].copy()
        w = r._W[:, 0].copy()
        nrm = math.hypot(w[0], w[1])
        if nrm > 1.0:  # |(Fx, Fy)| <= F_max, as the RTI controller applies it
            w[:2] /= nrm
        v = w * r.vscale
        self.last_solve_time = time.perf_counter() - t0
        return np.array([math.hypot(v[0], v[1]), math.atan2(v[1], v[0]) % (2 * math.pi), v[2]])
