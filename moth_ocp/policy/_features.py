"""The policy's view of the closed loop: inputs from the state, the reference over the MPC's
horizon and the previous control, in a translation-invariant frame; labels are the MPC's
first-stroke controls, scaled.

Inputs (``9 + 5 H`` as stored in the data): xdot, ydot, theta, thetadot, phi, phidot (the state
without its position), the previous control scaled as the MPC scales it (Fx / F_max, Fy / F_max,
tau / tau_max), and per stroke k = 1..H ahead: x_g - x, y_g - y (goal position relative to the
current position), xdot_g, ydot_g, theta_g - theta.  Labels (3): Fx / F_max, Fy / F_max,
tau / tau_max of the first stroke.

A policy may leave the previous control out (``prev_control=False``, ``6 + 5 H`` inputs,
:func:`input_columns`): the MPC's rate weight (1 per scaled control squared) is tiny next to its
tracking weights (1e4 per cm^2), so its first-stroke controls hardly depend on the previous one
(finite differences on flower states: |d label / d w_prev| < 5e-4), while along any smooth closed
loop the previous control correlates with the label; a network given it learns that shortcut
(d/d w_prev up to 0.45 in the first policy), a spurious feedback from its own output that the MPC
does not have.

Feature sets (``features``; the stored data always hold the ``"raw"`` columns above):

* ``"raw"``: the columns as stored.
* ``"drift"``: per stroke k the goal relative to where the moth would coast without control in
  k strokes, and the velocity errors: dx_gk - k dt xdot, dy_gk - k dt ydot, xdot_gk - xdot,
  ydot_gk - ydot, dtheta_gk - k dt thetadot (dt = 0.02 s, the stroke).  The same information by an
  invertible linear map, but near the flower's path these are the small differences the MPC acts
  on (a few 0.01 cm), where the raw dy_gk and k dt ydot are both up to a few cm: from raw inputs a
  network has to form those differences in its first layer by cancelling weights, which the
  pruning and the weights' finite precision blur.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["FEATURE_SETS", "drift_coefficients", "transform_inputs", "input_columns", "n_inputs",
           "policy_input_names", "policy_input_units", "policy_inputs",
           "LABEL_NAMES", "LABEL_UNITS",
           "F_MAX", "TAU_MAX", "controls_from_labels", "labels_from_controls"]

F_MAX = 44300.0  # g cm/s^2, MPCSettings.F[1]
TAU_MAX = 1e5  # g cm^2/s^2, max |MPCSettings.tau|
LABEL_NAMES = ("Fx_over_Fmax", "Fy_over_Fmax", "tau_over_taumax")
LABEL_UNITS = ("1 (per 44300 g*cm/s^2)", "1 (per 44300 g*cm/s^2)", "1 (per 1e5 g*cm^2/s^2)")
_STATE_IDX = [1, 3, 4, 5, 6, 7]
_STATE_NAMES = ("xdot", "ydot", "theta", "thetadot", "phi", "phidot")
_STATE_UNITS = ("cm/s", "cm/s", "rad", "rad/s", "rad", "rad/s")
FEATURE_SETS = ("raw", "drift")
STROKE_S = 0.02  # s, MothParams.dt: the stroke of the "drift" features
# per goal column (dx_g, dy_g, xdot_g, ydot_g, dtheta_g): the state column (index into the six state
# inputs) subtracted, and whether it is multiplied by k dt (positions) or not (velocities)
_DRIFT_STATE = (0, 1, 0, 1, 3)
_DRIFT_TIMES_K = (True, True, False, False, True)


def drift_coefficients(horizon: int, dt: float = STROKE_S) -> np.ndarray:
    """(H, 5) factors c such that the "drift" goal columns are raw - c * v, v = (xdot, ydot, xdot,
    ydot, thetadot) of the state (see the module docstring)."""
    k = np.arange(1, int(horizon) + 1, dtype=np.float64)[:, None]
    return np.where(np.array(_DRIFT_TIMES_K)[None, :], k * dt, 1.0)


def transform_inputs(Z: ArrayLike, horizon: int, prev_control: bool, features: str,
                     dt: float = STROKE_S) -> np.ndarray:
    """Raw policy inputs (n, 6 + 5 H) or (n, 9 + 5 H) (the columns of :func:`input_columns`) -> the
    feature set ``features`` (same shape): "raw" returns a copy, "drift" replaces each goal column
    by its drift-corrected value (module docstring)."""
    if features not in FEATURE_SETS:
        raise ValueError(f"policy input features must be one of {FEATURE_SETS}, got {features!r}")
    Z = np.array(Z, np.float64, ndmin=2)
    g0 = 9 if prev_control else 6
    if Z.shape[1] != g0 + 5 * int(horizon):
        raise ValueError(f"policy inputs must have {g0 + 5 * int(horizon)} columns for horizon {horizon} "
                         f"({'with' if prev_control else 'without'} the previous control), got {Z.shape[1]}")
    if features == "drift":
        v = Z[:, list(_DRIFT_STATE)]  # (n, 5)
        c = drift_coefficients(horizon, dt)  # (H, 5)
        Z[:, g0:] -= (c[None, :, :] * v[:, None, :]).reshape(len(Z), -1)
    return Z


def n_inputs(horizon: int, prev_control: bool = True) -> int:
    """Number of policy inputs: 6 state + (3 previous control) + 5 per horizon stroke."""
    return (9 if prev_control else 6) + 5 * int(horizon)


def input_columns(horizon: int, prev_control: bool = True) -> np.ndarray:
    """Indices into the stored ``9 + 5 H`` input columns of a policy's inputs (all, or without the
    previous control's three)."""
    cols = np.arange(9 + 5 * int(horizon))
    return cols if prev_control else np.delete(cols, [6, 7, 8])


def policy_input_names(horizon: int, prev_control: bool = True, features: str = "raw") -> tuple[str, ...]:
    """Names of the policy's inputs (stored data: ``features="raw"``)."""
    names = list(_STATE_NAMES) + ["Fx_prev_over_Fmax", "Fy_prev_over_Fmax", "tau_prev_over_taumax"]
    for k in range(1, horizon + 1):
        if features == "drift":
            names += [f"dx_g{k}-{k}dt*xdot", f"dy_g{k}-{k}dt*ydot", f"xdot_g{k}-xdot", f"ydot_g{k}-ydot",
                      f"dtheta_g{k}-{k}dt*thetadot"]
        else:
            names += [f"dx_g{k}", f"dy_g{k}", f"xdot_g{k}", f"ydot_g{k}", f"dtheta_g{k}"]
    return tuple(names[i] for i in input_columns(horizon, prev_control))


def policy_input_units(horizon: int, prev_control: bool = True) -> tuple[str, ...]:
    units = list(_STATE_UNITS) + ["1"] * 3 + ["cm", "cm", "cm/s", "cm/s", "rad"] * horizon
    return tuple(units[i] for i in input_columns(horizon, prev_control))


def policy_inputs(x: ArrayLike, goal: ArrayLike, w_prev: ArrayLike, prev_control: bool = True) -> np.ndarray:
    """x (8,) state, goal (H, 8) goal states at the next H stroke ends, w_prev (3,) scaled previous
    control -> inputs (9 + 5 H,), or (6 + 5 H,) without the previous control."""
    x = np.asarray(x, np.float64)
    g = np.asarray(goal, np.float64).reshape(-1, 8)
    rel = np.empty((len(g), 5))
    rel[:, 0] = g[:, 0] - x[0]
    rel[:, 1] = g[:, 2] - x[2]
    rel[:, 2] = g[:, 1]
    rel[:, 3] = g[:, 3]
    rel[:, 4] = g[:, 4] - x[4]
    if not prev_control:
        return np.concatenate([x[_STATE_IDX], rel.ravel()])
    return np.concatenate([x[_STATE_IDX], np.asarray(w_prev, np.float64).ravel(), rel.ravel()])


def controls_from_labels(w: ArrayLike) -> np.ndarray:
    """Scaled (Fx/F_max, Fy/F_max, tau/tau_max) (3,) -> (F, alpha in [0, 2 pi), tau), with the
    MPC's bounds enforced (|F| <= F_max, |tau| <= tau_max)."""
    w = np.asarray(w, np.float64)
    r = math.hypot(w[0], w[1])
    s = 1.0 / r if r > 1.0 else 1.0
    fx, fy = w[0] * s * F_MAX, w[1] * s * F_MAX
    tau = min(max(w[2], -1.0), 1.0) * TAU_MAX
    return np.array([math.hypot(fx, fy), math.atan2(fy, fx) % (2 * math.pi), tau])


def labels_from_controls(u: ArrayLike) -> np.ndarray:
    """(F, alpha, tau) -> scaled (Fx/F_max, Fy/F_max, tau/tau_max)."""
    u = np.asarray(u, np.float64)
    return np.array([u[0] * math.cos(u[1]) / F_MAX, u[0] * math.sin(u[1]) / F_MAX, u[2] / TAU_MAX])
