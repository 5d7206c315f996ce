"""The closed loop: a controller on the plant for a task, and its result.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..model import NU, NX
from ._controller import Controller
from ._plant import PlantSimulator
from ._tasks import Task

__all__ = ["ClosedLoopResult", "decision_schedule", "run_closed_loop"]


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


def decision_schedule(task: Task, controller: Controller, strokes: int | None,
                      owner: str) -> tuple[float, int, float, int, int]:
    """(dt, n_strokes, period, decisions per stroke, decisions K) of a closed-loop run: ``strokes``
    wing strokes (default: the task duration), one decision every ``controller.period`` s."""
    dt = controller.model.params.dt
    n_strokes = int(round(task.duration / dt)) if strokes is None else int(strokes)
    if n_strokes < 1:
        raise ValueError(f"{owner}: strokes must be >= 1, got {n_strokes}")
    period = controller.period
    per_stroke = max(1, int(round(dt / period)))
    return dt, n_strokes, period, per_stroke, n_strokes * per_stroke


def run_closed_loop(task: Task, controller: Controller, simulator: PlantSimulator | None = None,
                    strokes: int | None = None,
                    progress: Callable[[int, int], None] | None = None) -> ClosedLoopResult:
    """Run ``controller`` on ``simulator`` for ``strokes`` wing strokes (default: the task duration)."""
    sim = PlantSimulator() if simulator is None else simulator
    dt, n_strokes, period, per_stroke, K = decision_schedule(task, controller, strokes, "run_closed_loop")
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
