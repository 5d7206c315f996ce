"""Closed-loop control of the moth: model, controllers and plant simulator as separate objects.

* :class:`PredictionModel` -- the controller's view of the moth (parameters, per-stroke Radau mesh).
* :class:`MPCController` -- receding-horizon MPC: controls piecewise constant per wing stroke over
  ``horizon`` strokes, Radau IIA direct collocation, Ipopt, warm-started from the shifted previous
  solution.
* :class:`SamplingController` -- the sampling controller of the model's authors (spec mpc_task.md):
  draw random control sets, integrate each for one stroke, keep the best by a weighted squared
  end-state error, apply it for a fraction (25 %) of the stroke and draw again.
* :class:`PlantSimulator` -- the plant: CVODES reference integrator, optionally with other
  parameters (e.g. a heavier moth) and additive state noise.
* Tasks: :func:`hover_task` and :func:`flower_task`; :func:`run_closed_loop` ties them together.

Units: CGS and radians; states in STATE_NAMES order, controls (F, alpha, tau).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..integrate import Status, simulate
from ..model import NU, NX, MothParams
from ..ocp import NLP_STATE_SCALE, RADAU_A, force_vector_rhs
from ._controller import Controller

__all__ = ["Task", "hover_task", "flower_task", "flower_phases", "FLOWER_FREQUENCIES", "PredictionModel",
           "MPCSettings", "MPCController", "SamplingSettings", "SamplingController",
           "SimulatorSettings", "PlantSimulator", "ClosedLoopResult", "run_closed_loop",
           "rest_state"]

FLOWER_FREQUENCIES = (0.2, 0.3, 0.5, 0.7, 1.1, 1.7, 2.9, 4.3, 7.9, 13.7, 19.9)  # Hz


def _check_positive(owner: str, name: str, v, integer: bool = False) -> None:
    ok = isinstance(v, int) if integer else isinstance(v, (int, float))
    if not ok or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
        kind = "a positive integer" if integer else "a positive number"
        raise ValueError(f"{owner}.{name} must be {kind}, got {v!r}")


def _check_vector(owner: str, name: str, v, n: int, nonneg: bool = True) -> tuple[float, ...]:
    try:
        t = tuple(float(a) for a in v)
    except (TypeError, ValueError):
        raise TypeError(f"{owner}.{name} must be a sequence of {n} numbers, got {v!r}") from None
    if len(t) != n or not all(math.isfinite(a) for a in t) or (nonneg and any(a < 0 for a in t)):
        raise ValueError(f"{owner}.{name} must be {n} finite{' non-negative' if nonneg else ''} numbers,"
                         f" got {v!r}")
    return t


def _check_range(owner: str, name: str, v) -> tuple[float, float]:
    lo, hi = _check_vector(owner, name, v, 2, nonneg=False)
    if lo > hi:
        raise ValueError(f"{owner}.{name}: low {lo} > high {hi}")
    return lo, hi


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Task:
    """A tracking task: ``reference(t) -> (N, 8)`` goal states at times t (s), and a start state."""

    name: str
    x0: np.ndarray
    reference: object  # callable (t: ndarray) -> ndarray (len(t), 8)
    duration: float

    def goal(self, t) -> np.ndarray:
        return np.asarray(self.reference(np.atleast_1d(np.asarray(t, dtype=np.float64))))


def rest_state(theta: float = math.pi / 4, x: float = 0.0, y: float = 0.0,
               params: MothParams | None = None) -> np.ndarray:
    """Motionless state with the spring at rest: phi = theta + pi + beta_R."""
    p = MothParams() if params is None else params
    return np.array([x, 0.0, y, 0.0, theta, 0.0, theta + math.pi + p.beta_R, 0.0])


def hover_task(point=(0.0, 0.0), theta: float = math.pi / 4, duration: float = 0.5,
               x0=None) -> Task:
    """Hover at ``point`` (cm) with head-thorax angle theta (rad); starts at rest at the origin."""
    px, py = _check_vector("hover_task", "point", point, 2, nonneg=False)
    start = rest_state(theta) if x0 is None else np.asarray(x0, dtype=np.float64)
    goal = rest_state(theta, px, py)

    def ref(t):
        return np.tile(goal, (len(t), 1))

    return Task("hover", start, ref, float(duration))


def flower_phases(seed: int | None, n: int = len(FLOWER_FREQUENCIES)) -> np.ndarray:
    """Phases (rad) of the flower's sines: zeros for ``seed=None``, else uniform in [0, 2 pi)
    drawn by ``numpy.random.default_rng(seed)``."""
    if seed is None:
        return np.zeros(n)
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"flower phase seed must be a non-negative integer, got {seed!r}")
    return np.random.default_rng(int(seed)).uniform(0.0, 2 * np.pi, n)


def flower_task(duration: float = 10.0, theta: float = math.pi / 4,
                frequencies=FLOWER_FREQUENCIES, phases=None, phase_seed: int | None = None) -> Task:
    """Flower tracking (spec mpc_task.md): y_g = sum_f (1/f) sin(2 pi f t + phase_f) cm, x_g = 0,
    theta_g = theta.

    phases: (len(frequencies),) rad, or ``phase_seed`` to draw them (:func:`flower_phases`);
    default zero phases.  The moth starts at rest at the flower's position at t = 0.
    """
    fr = np.asarray(frequencies, dtype=np.float64)
    if phases is not None and phase_seed is not None:
        raise ValueError("flower_task: give phases or phase_seed, not both")
    ph = (flower_phases(phase_seed, len(fr)) if phases is None
          else np.asarray(_check_vector("flower_task", "phases", phases, len(fr), nonneg=False)))

    def ref(t):
        t = np.asarray(t, dtype=np.float64)[:, None]
        arg = 2 * np.pi * fr * t + ph
        y = np.sum(np.sin(arg) / fr, axis=1)
        ydot = np.sum(2 * np.pi * np.cos(arg), axis=1)
        out = np.tile(rest_state(theta), (len(y), 1))
        out[:, 2] = y
        out[:, 3] = ydot
        return out

    start = rest_state(theta, y=float(np.sum(np.sin(ph) / fr)))
    return Task("flower", start, ref, float(duration))


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PredictionModel:
    """The controller's model: parameters and the Radau steps of one stroke (s, summing to dt).

    The default is one 3-stage Radau IIA step (order 5, L-stable) per stroke: in closed loop on
    the flower task it tracks as well as five graded steps (RMS y 0.081 cm either way, measured)
    at a third of the solve time; the plant is always the exact reference integrator.
    """

    params: MothParams = field(default_factory=MothParams)
    stroke_steps: tuple[float, ...] = ()  # () = one step of params.dt

    def __post_init__(self) -> None:
        if not isinstance(self.params, MothParams):
            raise TypeError(f"PredictionModel.params must be a MothParams, got {type(self.params).__name__}")
        if len(self.stroke_steps) == 0:
            object.__setattr__(self, "stroke_steps", (self.params.dt,))
        steps = _check_vector("PredictionModel", "stroke_steps", self.stroke_steps, len(self.stroke_steps))
        if not steps or any(h <= 0 for h in steps):
            raise ValueError(f"PredictionModel.stroke_steps must be positive, got {self.stroke_steps!r}")
        if abs(sum(steps) - self.params.dt) > 1e-12:
            raise ValueError(f"PredictionModel.stroke_steps must sum to params.dt = {self.params.dt}, "
                             f"got {sum(steps)}")
        object.__setattr__(self, "stroke_steps", steps)


@dataclass(frozen=True)
class MPCSettings:
    """Ipopt MPC settings.

    horizon: strokes in the prediction.
    weights: (8,) weights on squared state errors at each stroke end, STATE_NAMES order, per
        (cm^2, (cm/s)^2, rad^2, (rad/s)^2); phi is not tracked by default.
    terminal_factor: multiplies the weights at the last stroke.
    rate_weight: (3,) weights on squared changes of (Fx / F_max, Fy / F_max, tau / tau_max)
        between strokes (the first one against the control applied last).
    F, tau: bounds (g cm/s^2, g cm^2/s^2); alpha is free (force vector variables).
    max_iter, tol: Ipopt options.
    """

    horizon: int = 4
    weights: tuple[float, ...] = (1e4, 1e-2, 1e4, 1e-2, 1e4, 1e-1, 0.0, 0.0)
    terminal_factor: float = 3.0
    rate_weight: tuple[float, float, float] = (1.0, 1.0, 1.0)
    F: tuple[float, float] = (0.0, 44300.0)
    tau: tuple[float, float] = (-1e5, 1e5)
    max_iter: int = 50
    tol: float = 1e-6

    def __post_init__(self) -> None:
        _check_positive("MPCSettings", "horizon", self.horizon, integer=True)
        object.__setattr__(self, "weights", _check_vector("MPCSettings", "weights", self.weights, NX))
        object.__setattr__(self, "rate_weight", _check_vector("MPCSettings", "rate_weight",
                                                              self.rate_weight, 3))
        _check_positive("MPCSettings", "terminal_factor", self.terminal_factor)
        _check_positive("MPCSettings", "max_iter", self.max_iter, integer=True)
        _check_positive("MPCSettings", "tol", self.tol)
        F = _check_range("MPCSettings", "F", self.F)
        if F[0] < 0 or F[1] <= 0:
            raise ValueError(f"MPCSettings.F must satisfy 0 <= low <= high, high > 0, got {self.F!r}")
        object.__setattr__(self, "F", F)
        object.__setattr__(self, "tau", _check_range("MPCSettings", "tau", self.tau))


def _to_controls(v: np.ndarray) -> np.ndarray:
    """(Fx, Fy, tau) -> (F, alpha in [0, 2 pi), tau)."""
    return np.array([math.hypot(v[0], v[1]), math.atan2(v[1], v[0]) % (2 * math.pi), v[2]])


class MPCController:
    """Receding-horizon MPC with Ipopt (one instance per thread; casadi Functions are not shared).

    ``step(x, t, goal) -> controls (3,)`` where goal (horizon, 8) are the goal states at the ends
    of the next strokes.  ``last_solve_time``, ``last_status`` and ``last_iterations`` describe the
    latest solve.  ``period`` is one stroke.
    """

    def __init__(self, model: PredictionModel | None = None, settings: MPCSettings | None = None):
        self.model = PredictionModel() if model is None else model
        self.settings = MPCSettings() if settings is None else settings
        s, m = self.settings, self.model
        self.period = m.params.dt
        f = force_vector_rhs(m.params)
        H = s.horizon
        steps = m.stroke_steps
        ns = len(steps)
        fmax = s.F[1]
        tmax = max(abs(s.tau[0]), abs(s.tau[1]), 1.0)
        self.vscale = np.array([fmax, fmax, tmax])
        xsc = NLP_STATE_SCALE

        W = ca.SX.sym("W", NU, H)  # scaled (Fx, Fy, tau) per stroke
        S = ca.SX.sym("S", NX, 3 * ns * H)  # stage states, (x - x0) / NLP_STATE_SCALE
        x0 = ca.SX.sym("x0", NX)
        goal = ca.SX.sym("goal", NX, H)
        w_prev = ca.SX.sym("w_prev", NU)
        wq = np.asarray(s.weights)
        g, obj = [], 0.0
        xk = x0
        col = 0
        for k in range(H):
            v = W[:, k] * self.vscale
            # Collocation equations of stroke k.
            for h in steps:
                z = [x0 + xsc * S[:, col + i] for i in range(3)]
                fz = [f(zi, v) for zi in z]
                for i in range(3):
                    g.append((z[i] - xk - h * sum(RADAU_A[i, j] * fz[j] for j in range(3))) / xsc
                             * (max(steps) / h))
                xk = z[2]
                col += 3
            # Tracking cost at the end of stroke k, control-rate cost.
            e = xk - goal[:, k]
            fac = s.terminal_factor if k == H - 1 else 1.0
            obj = obj + fac * ca.dot(wq, e**2)
            dw = W[:, k] - (w_prev if k == 0 else W[:, k - 1])
            obj = obj + ca.dot(np.asarray(s.rate_weight), dw**2)
        # Force magnitude per stroke.
        g_force = [ca.sumsqr(W[:2, k]) for k in range(H)]
        nlp = {"x": ca.vertcat(ca.vec(W), ca.vec(S)), "p": ca.vertcat(x0, ca.vec(goal), w_prev),
               "f": obj, "g": ca.vertcat(*g, *g_force)}
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": s.tol,
                "ipopt.max_iter": s.max_iter, "ipopt.warm_start_init_point": "yes",
                "ipopt.mu_init": 1e-3, "ipopt.warm_start_bound_push": 1e-6,
                "ipopt.warm_start_mult_bound_push": 1e-6, "calc_lam_p": False, "error_on_fail": False}
        self.solver = ca.nlpsol("moth_mpc", "ipopt", nlp, opts)
        self.H, self.ns = H, ns
        nw, nS = NU * H, NX * 3 * ns * H
        self.nw, self.nS = nw, nS
        ng = NX * 3 * ns * H
        self.lbg = np.r_[np.zeros(ng), np.full(H, (s.F[0] / fmax) ** 2)]
        self.ubg = np.r_[np.zeros(ng), np.ones(H)]
        lbw = np.tile([-1.0, -1.0, s.tau[0] / tmax], H)
        ubw = np.tile([1.0, 1.0, s.tau[1] / tmax], H)
        self.lbx = np.r_[lbw, np.full(nS, -np.inf)]
        self.ubx = np.r_[ubw, np.full(nS, np.inf)]
        self.reset()

    def reset(self) -> None:
        """Forget the warm start (the next solve starts from gravity-cancelling controls)."""
        self._x = None
        self._lam_g = None
        self._lam_x = None
        self._w_prev = None
        self.last_solve_time = 0.0
        self.last_status = ""
        self.last_iterations = 0

    def _cold_start(self, x: np.ndarray) -> np.ndarray:
        p = self.model.params
        weight = (p.m1 + p.m2) * p.g
        alpha = math.pi / 2 - x[4]
        w = np.array([weight * math.cos(alpha), weight * math.sin(alpha), 0.0]) / self.vscale
        return np.r_[np.tile(w, self.H), np.zeros(self.nS)]

    def step(self, x, t: float, goal) -> np.ndarray:
        """Solve from state x (8,) to goal states (horizon, 8) at the next stroke ends.

        Returns the first stroke's controls (F, alpha, tau)."""
        t0 = time.perf_counter()
        x = np.asarray(x, dtype=np.float64)
        goal = np.asarray(goal, dtype=np.float64).reshape(self.H, NX)
        if self._x is None:
            xinit = self._cold_start(x)
            w_prev = xinit[:3]
            args = {}
        else:
            # Shift the previous solution by one stroke (controls, stage states, multipliers).
            old = self._x
            W = old[: self.nw].reshape(self.H, NU)
            W = np.vstack([W[1:], W[-1:]])
            S = old[self.nw:].reshape(-1, NX)  # rows: stages
            per = 3 * self.ns
            S_abs = S * NLP_STATE_SCALE + self._x0
            S_abs = np.vstack([S_abs[per:], np.repeat(S_abs[-1:], per, axis=0)])
            S = (S_abs - x) / NLP_STATE_SCALE
            xinit = np.r_[W.ravel(), S.ravel()]
            w_prev = self._w_prev
            lam = self._lam_g
            ng = NX * per
            lam_coll = lam[: ng * self.H].reshape(self.H, ng)
            lam_coll = np.vstack([lam_coll[1:], lam_coll[-1:]])
            lamF = lam[ng * self.H:]
            lam_g = np.r_[lam_coll.ravel(), lamF[1:], lamF[-1:]]
            args = {"lam_g0": lam_g, "lam_x0": self._lam_x}
        pvec = np.r_[x, goal.ravel(), w_prev]  # goal rows are strokes: column-major (8, H)
        res = self.solver(x0=xinit, p=pvec, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg,
                          **args)
        st = self.solver.stats()
        sol = np.array(res["x"]).ravel()
        self.last_status = st.get("return_status", "unknown")
        self.last_iterations = int(st.get("iter_count", 0))
        if not np.all(np.isfinite(sol)):
            self.reset()
            sol = self._cold_start(x)
        else:
            self._x = sol
            self._x0 = x
            self._lam_g = np.array(res["lam_g"]).ravel()
            self._lam_x = np.array(res["lam_x"]).ravel()
        w = sol[:3]
        self._w_prev = w
        self.last_solve_time = time.perf_counter() - t0
        return _to_controls(w * self.vscale)


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SamplingSettings:
    """The authors' sampling controller (spec mpc_task.md).

    n_samples: random control sets per decision.
    F, alpha, tau: uniform sampling ranges (their code: tau in [-1e6, 1e6]).
    prediction: how long each sample is integrated, s (one stroke).
    replan_fraction: the best sample is applied for replan_fraction * prediction, then a new draw.
    weights: (8,) weights on squared end-state errors (x 1e9, xdot 1e-5, y 1e10, ydot 1e-5,
        theta 1e10, thetadot 1e8, abdomen not penalised).
    rtol: tolerance of the batched fast integrator used for the samples (theirs: ode45 at 1e-2).
    seed: random seed (reproducible draws).
    """

    n_samples: int = 2500
    F: tuple[float, float] = (0.0, 44300.0)
    alpha: tuple[float, float] = (0.0, 2 * math.pi)
    tau: tuple[float, float] = (-1e6, 1e6)
    prediction: float = 0.02
    replan_fraction: float = 0.25
    weights: tuple[float, ...] = (1e9, 1e-5, 1e10, 1e-5, 1e10, 1e8, 0.0, 0.0)
    rtol: float = 1e-5
    seed: int = 0

    def __post_init__(self) -> None:
        _check_positive("SamplingSettings", "n_samples", self.n_samples, integer=True)
        for name in ("F", "alpha", "tau"):
            object.__setattr__(self, name, _check_range("SamplingSettings", name, getattr(self, name)))
        if self.F[0] < 0:
            raise ValueError(f"SamplingSettings.F: a force magnitude cannot be negative, got {self.F!r}")
        _check_positive("SamplingSettings", "prediction", self.prediction)
        if not (0 < self.replan_fraction <= 1):
            raise ValueError("SamplingSettings.replan_fraction must be in (0, 1], "
                             f"got {self.replan_fraction!r}")
        object.__setattr__(self, "weights", _check_vector("SamplingSettings", "weights", self.weights, NX))
        _check_positive("SamplingSettings", "rtol", self.rtol)
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise ValueError(f"SamplingSettings.seed must be an integer, got {self.seed!r}")


class SamplingController:
    """Random-sampling controller: ``step(x, t, goal) -> controls``; ``period`` = replan interval.

    goal: (1, 8) goal state at t + prediction.  The samples are integrated by
    ``simulate(method="fast")`` (compiled Rodas4, batched over cores) to t + prediction.
    """

    def __init__(self, model: PredictionModel | None = None, settings: SamplingSettings | None = None):
        self.model = PredictionModel() if model is None else model
        self.settings = SamplingSettings() if settings is None else settings
        self.period = self.settings.prediction * self.settings.replan_fraction
        self.H = 1
        self.horizon_time = self.settings.prediction
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.settings.seed)
        self.last_solve_time = 0.0
        self.last_status = ""
        self.last_iterations = 0
        self.last_score = np.nan

    def draw(self, n: int) -> np.ndarray:
        s = self.settings
        lo = np.array([s.F[0], s.alpha[0], s.tau[0]])
        hi = np.array([s.F[1], s.alpha[1], s.tau[1]])
        return lo + (hi - lo) * self.rng.random((n, 3))

    def step(self, x, t: float, goal) -> np.ndarray:
        t0 = time.perf_counter()
        s = self.settings
        u = self.draw(s.n_samples)
        X0 = np.repeat(np.asarray(x, dtype=np.float64)[None, :], s.n_samples, axis=0)
        r = simulate(X0, u, params=self.model.params, method="fast", horizon=s.prediction,
                     rtol=s.rtol, atol=s.rtol, fallback=False)
        goal = np.asarray(goal, dtype=np.float64).reshape(-1, NX)[-1]
        score = np.sum(np.asarray(s.weights) * (r.xf - goal) ** 2, axis=1)
        score[~np.isfinite(score)] = np.inf
        best = int(np.argmin(score))
        self.last_score = float(score[best])
        self.last_status = "sampled"
        self.last_solve_time = time.perf_counter() - t0
        return u[best]


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SimulatorSettings:
    """The plant: parameters (may differ from the controller's: a heavier moth), noise, seed.

    noise_std: (8,) standard deviation of additive Gaussian state noise after each control period.
    """

    params: MothParams = field(default_factory=MothParams)
    noise_std: tuple[float, ...] = (0.0,) * 8
    seed: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.params, MothParams):
            raise TypeError("SimulatorSettings.params must be a MothParams, "
                            f"got {type(self.params).__name__}")
        object.__setattr__(self, "noise_std", _check_vector("SimulatorSettings", "noise_std",
                                                            self.noise_std, NX))
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise ValueError(f"SimulatorSettings.seed must be an integer, got {self.seed!r}")


class PlantSimulator:
    """Advances the true moth with the CVODES reference integrator (``simulate(method="reference")``)."""

    def __init__(self, settings: SimulatorSettings | None = None):
        self.settings = SimulatorSettings() if settings is None else settings
        self.rng = np.random.default_rng(self.settings.seed)

    def advance(self, x: np.ndarray, u: np.ndarray, duration: float) -> np.ndarray:
        r = simulate(x, u, params=self.settings.params, method="reference", horizon=duration, workers=1)
        if int(r.status) == Status.FAILED:
            raise RuntimeError(f"plant integration failed from state {x.tolist()} with controls {u.tolist()}")
        std = np.asarray(self.settings.noise_std)
        return r.xf + (self.rng.standard_normal(NX) * std if np.any(std > 0) else 0.0)


@dataclass(frozen=True)
class ClosedLoopResult:
    """Closed-loop run.

    t: (K+1,) times of the control decisions and the end, s.  x: (K+1, 8) plant states.
    u: (K, 3) applied controls.  goal: (K+1, 8) goal states at t.  solve_time: (K,) s per decision.
    status: (K,) solver status.  stroke_time: (S,) compute time per 20 ms stroke (sum of decisions).
    rms: RMS tracking error of (y, x, theta) over t[1:] (cm, cm, rad).
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    goal: np.ndarray
    solve_time: np.ndarray
    status: np.ndarray
    stroke_time: np.ndarray
    rms: dict
    controller: str

    def summary(self) -> dict:
        return {"controller": self.controller, "decisions": int(len(self.u)),
                "strokes": int(len(self.stroke_time)),
                "rms_y_cm": self.rms["y"], "rms_x_cm": self.rms["x"], "rms_theta_rad": self.rms["theta"],
                "stroke_time_median_s": float(np.median(self.stroke_time)),
                "stroke_time_p90_s": float(np.percentile(self.stroke_time, 90))}


def run_closed_loop(task: Task, controller: Controller, simulator: PlantSimulator | None = None,
                    strokes: int | None = None, progress=None) -> ClosedLoopResult:
    """Run ``controller`` on ``simulator`` for ``strokes`` wing strokes (default: the task duration)."""
    sim = PlantSimulator() if simulator is None else simulator
    dt = controller.model.params.dt
    n_strokes = int(round(task.duration / dt)) if strokes is None else int(strokes)
    if n_strokes < 1:
        raise ValueError(f"run_closed_loop: strokes must be >= 1, got {n_strokes}")
    period = controller.period
    per_stroke = max(1, int(round(dt / period)))
    K = n_strokes * per_stroke
    controller.reset()
    x = np.asarray(task.x0, dtype=np.float64).copy()
    ts = np.arange(K + 1) * period
    xs = np.empty((K + 1, NX))
    us = np.empty((K, NU))
    st = np.empty(K)
    status = []
    xs[0] = x
    H = controller.H
    horizon_time = getattr(controller, "horizon_time", None)
    for k in range(K):
        t = ts[k]
        if horizon_time is not None:
            goal = task.goal([t + horizon_time])
        else:
            goal = task.goal(t + dt * np.arange(1, H + 1))
        u = controller.step(x, t, goal)
        us[k] = u
        st[k] = controller.last_solve_time
        status.append(controller.last_status)
        x = sim.advance(x, u, period)
        xs[k + 1] = x
        if progress is not None:
            progress(k + 1, K)
    goals = task.goal(ts)
    err = xs[1:] - goals[1:]
    rms = {name: float(np.sqrt(np.mean(err[:, i] ** 2))) for name, i in (("y", 2), ("x", 0), ("theta", 4))}
    stroke_time = st.reshape(n_strokes, per_stroke).sum(axis=1)
    return ClosedLoopResult(t=ts, x=xs, u=us, goal=goals, solve_time=st,
                            status=np.array(status, dtype=object), stroke_time=stroke_time, rms=rms,
                            controller=type(controller).__name__)

