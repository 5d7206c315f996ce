"""Closed-loop control: tasks (``_tasks.py``), the :class:`Controller` protocol
(``_controller.py``), the MPC (``_mpc.py``), the real-time-iteration MPC (``_rti.py``) and
sampling (``_sampler.py``) controllers, the plant simulator (``_plant.py``) and
:func:`run_closed_loop` (``_loop.py``).  Network controllers (built in :mod:`moth_ocp.study`) plug
in through the same protocol."""

from ._controller import Controller
from ._loop import ClosedLoopResult, decision_schedule, run_closed_loop
from ._mpc import MPCController, MPCSettings, PredictionModel
from ._plant import PlantSimulator, SimulatorSettings
from ._rti import RTIController, RTISettings
from ._sampler import SamplingController, SamplingSettings
from ._tasks import FLOWER_FREQUENCIES, Task, flower_phases, flower_task, hover_task, rest_state

__all__ = ["FLOWER_FREQUENCIES", "ClosedLoopResult", "Controller", "decision_schedule", "MPCController",
           "MPCSettings",
           "PlantSimulator", "PredictionModel", "RTIController", "RTISettings", "SamplingController",
           "SamplingSettings", "SimulatorSettings",
           "Task", "flower_phases", "flower_task", "hover_task", "rest_state", "run_closed_loop"]
