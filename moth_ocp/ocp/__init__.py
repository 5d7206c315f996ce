"""Optimal control of one wing stroke: the Radau IIA collocation transcription (``_collocation.py``,
shared with the MPC in :mod:`moth_ocp.control`), the shooting solver (``_shooting.py``) and the
inverse problem x0 -> controls that reach a target position (``_inverse.py``).

Semi-public (for :mod:`moth_ocp.control` and tests): ``RADAU_A``, ``RADAU_C``, ``NLP_STATE_SCALE``,
``radau_mesh``, ``radau_equations`` (the collocation equations both build), ``force_vector_rhs``,
``shooting_solve``, ``position_sensitivity``, ``TARGET_NAMES``.
"""

from ._collocation import NLP_STATE_SCALE, RADAU_A, RADAU_C, force_vector_rhs, radau_equations, radau_mesh
from ._inverse import (
    FAST_TARGET_RESIDUAL_PER_RTOL,
    TARGET_NAMES,
    InverseBounds,
    InverseResult,
    InverseSettings,
    fast_target_residual_tol,
    solve_inverse,
    target_residual_tol,
)
from ._shooting import ShootingResult, ShootingSettings, position_sensitivity, shooting_solve

__all__ = ["FAST_TARGET_RESIDUAL_PER_RTOL", "NLP_STATE_SCALE", "RADAU_A", "RADAU_C", "TARGET_NAMES",
           "InverseBounds", "InverseResult", "InverseSettings", "ShootingResult", "ShootingSettings",
           "fast_target_residual_tol", "force_vector_rhs", "position_sensitivity", "radau_equations",
           "radau_mesh", "shooting_solve", "solve_inverse", "target_residual_tol"]
