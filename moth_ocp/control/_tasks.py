"""Closed-loop tasks: a start state and a goal trajectory (hover, the flower-tracking task).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..model import MothParams
from ._checks import check_vector as _check_vector

__all__ = ["Task", "hover_task", "flower_task", "flower_phases", "FLOWER_FREQUENCIES", "rest_state"]


FLOWER_FREQUENCIES = (0.2, 0.3, 0.5, 0.7, 1.1, 1.7, 2.9, 4.3, 7.9, 13.7, 19.9)  # Hz


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Task:
    """A tracking task: ``reference(t) -> (N, 8)`` goal states at times t (s), and a start state."""

    name: str
    x0: np.ndarray
    reference: Callable[[np.ndarray], np.ndarray]  # (t: ndarray) -> ndarray (len(t), 8)
    duration: float

    def goal(self, t: ArrayLike) -> np.ndarray:
        return np.asarray(self.reference(np.atleast_1d(np.asarray(t, dtype=np.float64))))


def rest_state(theta: float = math.pi / 4, x: float = 0.0, y: float = 0.0,
               params: MothParams | None = None) -> np.ndarray:
    """Motionless state with the spring at rest: phi = theta + pi + beta_R."""
    p = MothParams() if params is None else params
    return np.array([x, 0.0, y, 0.0, theta, 0.0, theta + math.pi + p.beta_R, 0.0])


def hover_task(point: Sequence[float] = (0.0, 0.0), theta: float = math.pi / 4, duration: float = 0.5,
               x0: ArrayLike | None = None) -> Task:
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
                frequencies: Sequence[float] = FLOWER_FREQUENCIES, phases: Sequence[float] | None = None,
                phase_seed: int | None = None) -> Task:
    """Flower tracking (docs/mpc.md): y_g = sum_f (1/f) sin(2 pi f t + phase_f) cm, x_g = 0,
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
