"""moth_ocp: optimal control of a two-ellipsoid hawkmoth model (Bustamante et al. 2022) and the
data pipeline for learning sparse neural controllers from it (Zahn et al. 2022).

Units are CGS (cm, g, s) and radians everywhere.  States are (x, xdot, y, ydot, theta, thetadot,
phi, phidot); controls are (F, alpha, tau), constant over one 0.02 s wing stroke.

The names below are re-exported from the subpackages that own them (see the README's
"Architecture"): ``model``, ``integrate``, ``ocp``, ``control`` (also as ``moth_ocp.mpc``),
``data``, ``inference``, ``study``, ``distributed``, ``service`` and ``cli``.
"""

from ._version import __version__
from .data import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    Dataset,
    DatasetSpec,
    GenerateResult,
    MinMaxScaler,
    NetworkData,
    ValidationReport,
    controls_from_outputs,
    generate_dataset,
    load_network_data,
    load_scalers,
    network_inputs,
    network_outputs,
    open_dataset,
    sample_inputs,
    save_scalers,
    validate_dataset,
)
from .integrate import SimResult, Status, simulate
from .model import (
    CONTROL_NAMES,
    CONTROL_UNITS,
    NU,
    NX,
    STATE_NAMES,
    STATE_UNITS,
    MothModel,
    MothParams,
    SamplingRanges,
    build_model,
)
from .ocp import InverseBounds, InverseResult, InverseSettings, ShootingSettings, solve_inverse

__all__ = [
    "Dataset", "DatasetSpec", "GenerateResult", "NetworkData", "ValidationReport", "generate_dataset",
    "load_network_data", "load_scalers", "open_dataset", "sample_inputs", "save_scalers",
    "validate_dataset",
    "InverseBounds", "InverseResult", "InverseSettings", "ShootingSettings", "solve_inverse",
    "CONTROL_NAMES", "CONTROL_UNITS", "INPUT_NAMES", "NU", "NX", "OUTPUT_NAMES", "STATE_NAMES",
    "STATE_UNITS", "MinMaxScaler", "MothModel", "MothParams", "SamplingRanges", "SimResult",
    "Status", "build_model", "controls_from_outputs", "network_inputs", "network_outputs",
    "simulate", "__version__",
]
