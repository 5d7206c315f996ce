"""One closed-loop flight with a summary: RMS errors (whole run and from 1 s on), compute per
stroke and a divergence verdict; a diverging run stops early instead of integrating a lost moth.
"""

from __future__ import annotations

import math

import numpy as np

from ..control import ClosedLoopResult, PlantSimulator, Task, decision_schedule
from ..model import NU, NX

__all__ = ["DIVERGENCE_LIMITS", "fly", "flight_summary"]

# |x - x_g| cm, |y - y_g| cm, |theta - theta_g| rad beyond which the moth has lost the target.
DIVERGENCE_LIMITS = {"x_cm": 10.0, "y_cm": 10.0, "theta_rad": math.pi / 2}
_AXES = (("y", 2), ("x", 0), ("theta", 4))


def _rms(err: np.ndarray) -> dict:
    if len(err) == 0:
        return {n: float("nan") for n, _ in _AXES}
    return {n: float(np.sqrt(np.mean(err[:, i] ** 2))) for n, i in _AXES}


def _lost(e: np.ndarray, limits: dict) -> bool:
    return (not np.all(np.isfinite(e)) or abs(e[0]) > limits["x_cm"] or abs(e[2]) > limits["y_cm"]
            or abs(e[4]) > limits["theta_rad"])


def fly(task: Task, controller, simulator: PlantSimulator | None = None, strokes: int | None = None,
        *, stop_on_divergence: bool = True, limits: dict | None = None,
        progress=None) -> tuple[ClosedLoopResult, dict]:
    """Like :func:`moth_ocp.control.run_closed_loop`, plus the divergence check: returns
    (result, summary).  The run stops at the first decision where the plant integration fails or
    the error leaves ``limits`` (:data:`DIVERGENCE_LIMITS`) when ``stop_on_divergence``.

    summary: controller, strokes, strokes_flown, rms_y_cm, rms_x_cm, rms_theta_rad, the same from
    1 s on (``*_after_1s``), stroke_time_median_s / _p90_s (controller compute per stroke),
    diverged (bool), diverged_at_s (or None), divergence_reason.
    """
    limits = dict(DIVERGENCE_LIMITS if limits is None else limits)
    sim = PlantSimulator() if simulator is None else simulator
    dt, n_strokes, period, per_stroke, K = decision_schedule(task, controller, strokes, "fly")
    controller.reset()
    x = np.asarray(task.x0, dtype=np.float64).copy()
    ts = np.arange(K + 1) * period
    xs = np.full((K + 1, NX), np.nan)
    us = np.full((K, NU), np.nan)
    st = np.zeros(K)
    status: list[str] = []
    xs[0] = x
    H = controller.H
    horizon_time = getattr(controller, "horizon_time", None)
    reason, k_end, div_t = "", K, None
    for k in range(K):
        t = ts[k]
        goal = (task.goal([t + horizon_time]) if horizon_time is not None
                else task.goal(t + dt * np.arange(1, H + 1)))
        u = controller.step(x, t, goal)
        us[k] = u
        st[k] = controller.last_solve_time
        status.append(controller.last_status)
        try:
            x = sim.advance(x, np.asarray(u, np.float64), period)
        except RuntimeError as e:
            reason = reason or f"plant integration failed: {e}"
            div_t = ts[k + 1] if div_t is None else div_t
            k_end = k + 1
            break
        xs[k + 1] = x
        if progress is not None:
            progress(k + 1, K)
        if not reason and _lost(x - task.goal([ts[k + 1]])[0], limits):
            reason, div_t = "error beyond the divergence limits", float(ts[k + 1])
            if stop_on_divergence:
                k_end = k + 1
                break
    n_done = k_end // per_stroke
    kk = n_done * per_stroke
    goals = task.goal(ts)
    err = xs[1:kk + 1] - goals[1:kk + 1]
    ok = np.all(np.isfinite(err), axis=1)
    rms = _rms(err[ok])
    after = (ts[1:kk + 1] >= 1.0 - 1e-9) & ok
    rms1 = _rms(err[after])
    stroke_time = st[:kk].reshape(n_done, per_stroke).sum(axis=1) if n_done else st[:k_end]
    res = ClosedLoopResult(t=ts[:kk + 1], x=xs[:kk + 1], u=us[:kk], goal=goals[:kk + 1], solve_time=st[:kk],
                           status=np.array(status[:kk], dtype=object), stroke_time=stroke_time, rms=rms,
                           controller=getattr(controller, "label", type(controller).__name__))
    diverged = bool(reason)
    summ = flight_summary(res, n_strokes, rms1, diverged, reason,
                          None if div_t is None else float(div_t), limits)
    return res, summ


def flight_summary(res: ClosedLoopResult, strokes: int, rms_after_1s: dict, diverged: bool,
                   reason: str, diverged_at: float | None, limits: dict) -> dict:
    stt = np.asarray(res.stroke_time)
    return {"controller": res.controller, "strokes": int(strokes), "strokes_flown": int(len(stt)),
            "rms_y_cm": res.rms["y"], "rms_x_cm": res.rms["x"], "rms_theta_rad": res.rms["theta"],
            "rms_y_cm_after_1s": rms_after_1s["y"], "rms_x_cm_after_1s": rms_after_1s["x"],
            "rms_theta_rad_after_1s": rms_after_1s["theta"],
            "stroke_time_median_s": float(np.median(stt)) if len(stt) else float("nan"),
            "stroke_time_p90_s": float(np.percentile(stt, 90)) if len(stt) else float("nan"),
            "diverged": bool(diverged), "diverged_at_s": diverged_at, "divergence_reason": reason,
            "divergence_limits": limits}
