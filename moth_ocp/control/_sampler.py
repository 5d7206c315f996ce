"""The sampling controller of the model's authors (docs/mpc.md): draw random control sets,
integrate each for one stroke, keep the best by a weighted squared end-state error.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..integrate import simulate
from ..model import NX
from ._checks import check_positive as _check_positive
from ._checks import check_range as _check_range
from ._checks import check_vector as _check_vector
from ._mpc import PredictionModel

__all__ = ["SamplingSettings", "SamplingController"]


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SamplingSettings:
    """The authors' sampling controller (docs/mpc.md).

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

    def step(self, x: ArrayLike, t: float, goal: ArrayLike) -> np.ndarray:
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
