"""The metrics of the network-versus-optimizer study: small pure functions on arrays.

Units: controls F [g cm/s^2], alpha [rad], tau [g cm^2/s^2]; force vector Fx, Fy [g cm/s^2];
positions x, y [cm], angles theta, phi [rad]; velocities cm/s and rad/s; times in s.  Network
outputs are in OUTPUT_NAMES order (Fx, Fy, tau, xdot_f, ydot_f, phidot_f, thetadot_f).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..data import OUTPUT_NAMES
from ..model import POSITION_INDEX, POSITION_NAMES, POSITION_UNITS

__all__ = ["stats", "wrap_angle", "scaled_mse", "output_errors", "control_errors", "final_position_errors",
           "velocity_errors", "tracking_rms", "speedup", "time_call", "warm_start_summary"]

POS_IDX = POSITION_INDEX  # x, y, theta, phi in the state
POS_NAMES = POSITION_NAMES
POS_UNITS = POSITION_UNITS
# predicted final velocities (outputs 3..6: xdot_f, ydot_f, phidot_f, thetadot_f) in the state
VEL_OUT_STATE = (1, 3, 7, 5)
VEL_NAMES = ("xdot_f", "ydot_f", "phidot_f", "thetadot_f")


def stats(a: ArrayLike) -> dict:
    """Summary of errors a (n,): n, mean |a|, rms, median |a|, p95 |a|, max |a| (NaN dropped)."""
    a = np.asarray(a, np.float64).ravel()
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"n": 0}
    b = np.abs(a)
    return {
        "n": int(a.size),
        "mean_abs": float(b.mean()),
        "rms": float(np.sqrt(np.mean(a * a))),
        "median_abs": float(np.median(b)),
        "p95_abs": float(np.percentile(b, 95)),
        "max_abs": float(b.max()),
    }


def wrap_angle(a: ArrayLike) -> np.ndarray:
    """Angles (any shape, rad) mapped to [-pi, pi)."""
    return np.mod(np.asarray(a, np.float64) + np.pi, 2 * np.pi) - np.pi


def scaled_mse(pred: ArrayLike, true: ArrayLike) -> dict:
    """The paper's loss on scaled outputs pred, true (n, 7): mean over outputs of the MSE, plus
    the MSE of each output column."""
    pred, true = np.asarray(pred, np.float64), np.asarray(true, np.float64)
    if pred.shape != true.shape or pred.ndim != 2:
        raise ValueError(f"scaled_mse: shapes differ or are not 2-D: {pred.shape} vs {true.shape}")
    per = np.mean((pred - true) ** 2, axis=0)
    return {"loss": float(per.mean()), "per_output": per.tolist()}


def output_errors(pred: ArrayLike, true: ArrayLike, names: Sequence[str] = OUTPUT_NAMES) -> dict:
    """Physical output errors pred - true (n, k): {name: stats}."""
    pred, true = np.asarray(pred, np.float64), np.asarray(true, np.float64)
    if pred.shape != true.shape or pred.ndim != 2 or pred.shape[1] != len(names):
        raise ValueError(
            f"output_errors: expected two (n, {len(names)}) arrays, got {pred.shape}, {true.shape}"
        )
    return {n: stats(pred[:, j] - true[:, j]) for j, n in enumerate(names)}


def control_errors(u_pred: ArrayLike, u_true: ArrayLike) -> dict:
    """Control errors of (n, 3) (F, alpha, tau) arrays: {"F", "alpha" (wrapped), "tau"}: stats."""
    u_pred, u_true = np.asarray(u_pred, np.float64), np.asarray(u_true, np.float64)
    if u_pred.shape != u_true.shape or u_pred.ndim != 2 or u_pred.shape[1] != 3:
        raise ValueError(f"control_errors: expected two (n, 3) arrays, got {u_pred.shape}, {u_true.shape}")
    d = u_pred - u_true
    d[:, 1] = wrap_angle(d[:, 1])
    return {"F": stats(d[:, 0]), "alpha": stats(d[:, 1]), "tau": stats(d[:, 2])}


def final_position_errors(xf: ArrayLike, target: ArrayLike) -> dict:
    """Final-position error of simulated final states xf (n, 8) against target (n, 4) =
    (x_f, y_f, theta_f, phi_f): {"x", "y" (cm), "theta", "phi" (rad, wrapped)}: stats, and
    "max_abs_per_row" (n,) list-free summary stats of the row-wise max over the four."""
    xf, target = np.asarray(xf, np.float64), np.asarray(target, np.float64)
    if xf.ndim != 2 or xf.shape[1] != 8 or target.shape != (len(xf), 4):
        raise ValueError(f"final_position_errors: expected (n, 8) and (n, 4), got {xf.shape}, {target.shape}")
    d = xf[:, list(POS_IDX)] - target
    d[:, 2:] = wrap_angle(d[:, 2:])
    out = {n: stats(d[:, j]) for j, n in enumerate(POS_NAMES)}
    out["row_max"] = stats(np.max(np.abs(d), axis=1))
    return out


def velocity_errors(y_pred: ArrayLike, xf: ArrayLike) -> dict:
    """Predicted final velocities (outputs 3..6 of y_pred (n, 7), physical) against the simulated
    final states xf (n, 8): {xdot_f, ydot_f (cm/s), phidot_f, thetadot_f (rad/s)}: stats."""
    y_pred, xf = np.asarray(y_pred, np.float64), np.asarray(xf, np.float64)
    if y_pred.ndim != 2 or y_pred.shape[1] != 7 or xf.shape != (len(y_pred), 8):
        raise ValueError(f"velocity_errors: expected (n, 7) and (n, 8), got {y_pred.shape}, {xf.shape}")
    return {
        n: stats(y_pred[:, 3 + j] - xf[:, s])
        for j, (n, s) in enumerate(zip(VEL_NAMES, VEL_OUT_STATE, strict=True))
    }


def tracking_rms(x: ArrayLike, goal: ArrayLike, idx: Sequence[int] = (0, 2, 4)) -> dict:
    """RMS of x - goal over time for state columns idx (default x, y, theta): x, goal (T, 8)."""
    x, goal = np.asarray(x, np.float64), np.asarray(goal, np.float64)
    if x.shape != goal.shape:
        raise ValueError(f"tracking_rms: shapes differ: {x.shape} vs {goal.shape}")
    names = ("x", "xdot", "y", "ydot", "theta", "thetadot", "phi", "phidot")
    return {names[i]: float(np.sqrt(np.mean((x[:, i] - goal[:, i]) ** 2))) for i in idx}


def speedup(t_slow: float, t_fast: float) -> float:
    """t_slow / t_fast (inf when t_fast is 0, NaN when either is not finite)."""
    if not (np.isfinite(t_slow) and np.isfinite(t_fast)):
        return float("nan")
    return float("inf") if t_fast == 0 else float(t_slow / t_fast)


def time_call(fn: Callable[..., object], *, min_time: float = 0.2, max_repeats: int = 1000,
              warmup: int = 1) -> dict:
    """Wall time of fn() (s): warm-up calls, then repeats until min_time; best and median."""
    for _ in range(warmup):
        fn()
    times: list[float] = []
    t_end = time.perf_counter() + min_time
    while len(times) < max_repeats and (len(times) < 3 or time.perf_counter() < t_end):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    ts = np.asarray(times)
    return {"best_s": float(ts.min()), "median_s": float(np.median(ts)), "repeats": int(len(ts))}


def warm_start_summary(cold: Any, warm: Any) -> dict:
    """Cold (default start) against warm (network's prediction first) results of solve_inverse
    (anything with success (n,), iterations (n,), solve_time (n,) s, residual (n,))."""
    out: dict[str, Any] = {}
    for name, r in (("cold", cold), ("warm", warm)):
        s = np.asarray(r.success, bool)
        out[name] = {
            "n": int(s.size),
            "success_rate": float(s.mean()) if s.size else float("nan"),
            "iterations_mean": float(np.mean(r.iterations)),
            "iterations_median": float(np.median(r.iterations)),
            "solve_time_mean_s": float(np.mean(r.solve_time)),
            "solve_time_median_s": float(np.median(r.solve_time)),
            "residual_median": float(np.median(r.residual)),
            "residual_max": float(np.max(r.residual)),
        }
    out["time_ratio_cold_over_warm"] = speedup(
        out["cold"]["solve_time_mean_s"], out["warm"]["solve_time_mean_s"]
    )
    return out


# ------------------------------------------------------------------------------------ driver
