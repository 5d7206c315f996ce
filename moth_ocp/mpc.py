"""Public MPC API (do-mpc style: model, controller and simulator are separate objects).

The implementation lives in :mod:`moth_ocp.control`; this module keeps the old import path.
"""

from .control import (
    FLOWER_FREQUENCIES,
    ClosedLoopResult,
    Controller,
    MPCController,
    MPCSettings,
    PlantSimulator,
    PredictionModel,
    RTIController,
    RTISettings,
    SamplingController,
    SamplingSettings,
    SimulatorSettings,
    Task,
    flower_task,
    hover_task,
    rest_state,
    run_closed_loop,
)

__all__ = ["FLOWER_FREQUENCIES", "ClosedLoopResult", "Controller", "MPCController", "MPCSettings",
           "PlantSimulator", "PredictionModel", "RTIController", "RTISettings", "SamplingController",
           "SamplingSettings",
           "SimulatorSettings", "Task", "flower_task", "hover_task", "rest_state", "run_closed_loop"]
