"""Public MPC API (do-mpc style: model, controller and simulator are separate objects).

See :mod:`moth_ocp._mpc` for the implementation.
"""

from ._mpc import (
    FLOWER_FREQUENCIES,
    ClosedLoopResult,
    MPCController,
    MPCSettings,
    PlantSimulator,
    PredictionModel,
    SamplingController,
    SamplingSettings,
    SimulatorSettings,
    Task,
    flower_task,
    hover_task,
    rest_state,
    run_closed_loop,
)

__all__ = ["FLOWER_FREQUENCIES", "ClosedLoopResult", "MPCController", "MPCSettings", "PlantSimulator",
           "PredictionModel", "SamplingController", "SamplingSettings", "SimulatorSettings", "Task",
           "flower_task", "hover_task", "rest_state", "run_closed_loop"]
