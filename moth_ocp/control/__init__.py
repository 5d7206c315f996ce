"""Closed-loop control: tasks, the :class:`Controller` protocol, the MPC and sampling controllers,
the plant simulator and :func:`run_closed_loop` (network controllers, built in
:mod:`moth_ocp.study`, plug in through the same protocol)."""

from ._controller import Controller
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
    flower_phases,
    flower_task,
    hover_task,
    rest_state,
    run_closed_loop,
)

__all__ = ["FLOWER_FREQUENCIES", "ClosedLoopResult", "Controller", "MPCController", "MPCSettings",
           "PlantSimulator", "PredictionModel", "SamplingController", "SamplingSettings", "SimulatorSettings",
           "Task", "flower_phases", "flower_task", "hover_task", "rest_state", "run_closed_loop"]
