"""The interface every closed-loop controller implements (MPC, the sampling baseline, networks)."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["Controller"]


@runtime_checkable
class Controller(Protocol):
    """What :func:`run_closed_loop` needs from a controller.

    model: the controller's :class:`PredictionModel` (``model.params.dt`` is the stroke length).
    period: seconds between two decisions.  H: number of goal points ``step`` receives when the
    controller has no ``horizon_time`` (one goal state per stroke ahead); a controller with a
    ``horizon_time`` attribute (s) receives the single goal at ``t + horizon_time`` instead.
    step(x (8,), t [s], goal (k, 8)) -> u (3,) applies the decision; afterwards
    ``last_solve_time`` (s) and ``last_status`` (str) describe it.  reset() forgets warm starts.
    """

    model: Any
    period: float
    H: int
    last_solve_time: float
    last_status: str

    def reset(self) -> None: ...

    def step(self, x: np.ndarray, t: float, goal: np.ndarray) -> np.ndarray: ...
