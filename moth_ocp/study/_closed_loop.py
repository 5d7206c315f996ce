"""The network as a controller over many wing strokes, against the Ipopt MPC and the sampler.

:class:`NetworkController` has the controller interface of :func:`moth_ocp.mpc.run_closed_loop`
(``model``, ``period``, ``H``, ``horizon_time``, ``reset()``, ``step(x, t, goal) -> (F, alpha,
tau)``, ``last_solve_time``, ``last_status``), so the three controllers run on the same plant (the
CVODES reference integrator) and the same tasks (flower tracking, hover).

Once per 20 ms stroke the network is asked for the controls that bring the moth from its current
state to the goal position (x, y, theta, phi) one stroke ahead.  Two ways of chaining:

* ``feedback="state"``: the next input is the simulated (true) state - closed loop;
* ``feedback="predicted"``: the next input is the network's own prediction (the goal position it
  aimed at and its predicted final velocities) - open-loop chaining of 20 ms predictions, as the
  paper suggests; errors accumulate since nothing corrects them.

Angles: the network was trained on theta_i, phi_i in [0, 2 pi); inputs are reduced to that range
and the goal angles are taken relative to them (the nearest equivalent angle).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..data import controls_from_outputs, network_inputs
from ..model import MothParams

__all__ = ["NetworkController", "ClosedLoopConfig", "run_closed_loop_study", "out_of_range"]

_TWO_PI = 2 * math.pi


def _wrap(a):
    return np.mod(np.asarray(a, np.float64) + np.pi, _TWO_PI) - np.pi


class NetworkController:
    """A trained network (``predict``: physical inputs (n, 10) -> physical outputs (n, 7)) as a
    controller.  feedback: "state" or "predicted" (see the module docstring)."""

    def __init__(self, predict: Callable[[np.ndarray], np.ndarray], params: MothParams | None = None,
                 feedback: str = "state", label: str = "network",
                 x_range: tuple[ArrayLike, ArrayLike] | None = None):
        from ..control import PredictionModel

        if feedback not in ("state", "predicted"):
            raise ValueError(f"feedback must be 'state' or 'predicted', got {feedback!r}")
        self.predict = predict
        self.model = PredictionModel() if params is None else PredictionModel(params=params)
        self.period = self.model.params.dt
        self.H = 1
        self.horizon_time = self.model.params.dt
        self.feedback = feedback
        self.label = label
        self.x_range = x_range  # (lo (10,), hi (10,)) training input range, for out-of-range counts
        self.reset()

    def reset(self) -> None:
        self.belief = None
        self.last_solve_time = 0.0
        self.last_status = ""
        self.n_out_of_range = 0
        self.inputs: list[np.ndarray] = []

    def inputs_for(self, x: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Network inputs (1, 10) for state x (8,) and goal state (8,) one stroke ahead."""
        x0 = np.asarray(x, np.float64).copy()
        th, ph = np.mod(x0[4], _TWO_PI), np.mod(x0[6], _TWO_PI)
        xf = np.asarray(goal, np.float64).copy()
        xf[4] = th + _wrap(goal[4] - x0[4])
        xf[6] = ph + _wrap(goal[6] - x0[6])
        x0[4], x0[6] = th, ph
        return network_inputs(x0[None], xf[None])

    def step(self, x: ArrayLike, t: float, goal: ArrayLike) -> np.ndarray:
        t0 = time.perf_counter()
        g = np.asarray(goal, np.float64).reshape(-1, 8)[-1]
        src = np.asarray(x, np.float64) if (self.feedback == "state" or self.belief is None) else self.belief
        X = self.inputs_for(src, g)
        Y = np.asarray(self.predict(X), np.float64)
        u = controls_from_outputs(Y)[0]
        self.last_solve_time = time.perf_counter() - t0
        self.inputs.append(X[0])
        if self.x_range is not None:
            lo, hi = self.x_range
            self.n_out_of_range += int(np.any((X[0] < lo) | (X[0] > hi)))
        # the network's own view of the state one stroke ahead: the goal position, its velocities
        b = g.copy()
        b[1], b[3], b[7], b[5] = Y[0, 3], Y[0, 4], Y[0, 5], Y[0, 6]
        self.belief = b
        self.last_status = "predicted"
        return u


def out_of_range(X: ArrayLike, lo: ArrayLike, hi: ArrayLike) -> dict:
    """How many rows of network inputs X (n, 10) leave the training box [lo, hi], per input."""
    X = np.asarray(X, np.float64)
    bad = (X < lo) | (X > hi)
    return {"rows": int(bad.any(axis=1).sum()), "per_input": bad.sum(axis=0).tolist(), "n": int(len(X))}


@dataclass(frozen=True)
class ClosedLoopConfig:
    """tasks: names among "flower", "hover"; flower_duration / hover_duration in s;
    controllers: among "network_state", "network_predicted", "mpc", "sampler";
    sampler_samples: draws per decision of the sampler (authors: 2500)."""

    tasks: tuple[str, ...] = ("flower", "hover")
    flower_duration: float = 1.0
    hover_duration: float = 0.4
    controllers: tuple[str, ...] = ("network_state", "network_predicted", "mpc", "sampler")
    sampler_samples: int = 2500

    def __post_init__(self) -> None:
        for t in self.tasks:
            if t not in ("flower", "hover"):
                raise ValueError(f"ClosedLoopConfig.tasks: unknown task {t!r}")
        for c in self.controllers:
            if c not in ("network_state", "network_predicted", "mpc", "sampler"):
                raise ValueError(f"ClosedLoopConfig.controllers: unknown controller {c!r}")
        for name in ("flower_duration", "hover_duration"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.02):
                raise ValueError(f"ClosedLoopConfig.{name} must be >= one stroke (0.02 s), got {v!r}")
        if not isinstance(self.sampler_samples, int) or self.sampler_samples < 1:
            raise ValueError(
                f"ClosedLoopConfig.sampler_samples must be an integer >= 1, got {self.sampler_samples!r}"
            )


def run_closed_loop_study(
    predict: Callable[[np.ndarray], np.ndarray], cfg: ClosedLoopConfig | None = None, *,
    x_range: tuple[ArrayLike, ArrayLike] | None = None, label: str = "network",
    log: Callable[[str], object] = print,
) -> tuple[dict, dict]:
    """Run every controller on every task.  predict: physical (n, 10) -> physical (n, 7).

    Returns (summary dict (JSON-ready), trajectories {f"{task}/{controller}/{field}": array}) with
    fields t (K+1,), x (K+1, 8), goal (K+1, 8), u (K, 3), stroke_time (S,) s.
    A controller whose run breaks (e.g. the plant integration fails after a wild control) is
    reported with its error instead of numbers.
    """
    from ..control import (
        Controller,
        MPCController,
        SamplingController,
        SamplingSettings,
        flower_task,
        hover_task,
        run_closed_loop,
    )

    cfg = ClosedLoopConfig() if cfg is None else cfg
    tasks = {
        "flower": lambda: flower_task(duration=cfg.flower_duration),
        "hover": lambda: hover_task(point=(0.0, 0.0), duration=cfg.hover_duration),
    }
    summary: dict = {
        "config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
        "network": label,
        "runs": {},
    }
    arrays: dict = {}
    for tname in cfg.tasks:
        task = tasks[tname]()
        for cname in cfg.controllers:
            ctl: Controller
            if cname == "network_state":
                ctl = NetworkController(predict, feedback="state", x_range=x_range)
            elif cname == "network_predicted":
                ctl = NetworkController(predict, feedback="predicted", x_range=x_range)
            elif cname == "mpc":
                ctl = MPCController()
            else:
                ctl = SamplingController(settings=SamplingSettings(n_samples=cfg.sampler_samples))
            t0 = time.perf_counter()
            key = f"{tname}/{cname}"
            try:
                r = run_closed_loop(task, ctl)
            except (RuntimeError, ValueError) as e:
                summary["runs"][key] = {"error": str(e), "wall_s": time.perf_counter() - t0}
                log(f"  {key}: failed ({e})")
                continue
            s = r.summary()
            s["wall_s"] = time.perf_counter() - t0
            s["stroke_time_mean_s"] = float(np.mean(r.stroke_time))
            err = r.x[1:] - r.goal[1:]
            s["final_error"] = {
                "x_cm": float(err[-1, 0]),
                "y_cm": float(err[-1, 2]),
                "theta_rad": float(err[-1, 4]),
            }
            s["max_abs_error"] = {
                "x_cm": float(np.max(np.abs(err[:, 0]))),
                "y_cm": float(np.max(np.abs(err[:, 2]))),
                "theta_rad": float(np.max(np.abs(err[:, 4]))),
            }
            if isinstance(ctl, NetworkController) and x_range is not None:
                s["inputs_out_of_training_range"] = out_of_range(np.array(ctl.inputs), *x_range)
            summary["runs"][key] = s
            for fld in ("t", "x", "goal", "u", "stroke_time"):
                arrays[f"{key}/{fld}"] = np.asarray(getattr(r, fld), np.float64)
            log(
                f"  {key}: rms y {s['rms_y_cm']:.3g} cm, x {s['rms_x_cm']:.3g} cm, theta "
                f"{s['rms_theta_rad']:.3g} rad; {s['stroke_time_mean_s'] * 1e3:.3g} ms compute/stroke"
            )
    return summary, arrays
