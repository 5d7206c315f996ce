"""moth_ocp: optimal control of a two-ellipsoid hawkmoth model (Bustamante et al. 2022) and the
data pipeline for learning sparse neural controllers from it (Zahn et al. 2022).

Units are CGS (cm, g, s) and radians everywhere.  States are (x, xdot, y, ydot, theta, thetadot,
phi, phidot); controls are (F, alpha, tau), constant over one 0.02 s wing stroke.
"""

from ._datasets import (
    Dataset,
    DatasetSpec,
    GenerateResult,
    NetworkData,
    ValidationReport,
    generate_dataset,
    load_network_data,
    load_scalers,
    open_dataset,
    sample_inputs,
    save_scalers,
    validate_dataset,
)
from ._features import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    MinMaxScaler,
    controls_from_outputs,
    network_inputs,
    network_outputs,
)
from ._inverse import InverseBounds, InverseResult, InverseSettings, solve_inverse
from ._model import NU, NX, MothModel, build_model
from ._params import (
    CONTROL_NAMES,
    CONTROL_UNITS,
    STATE_NAMES,
    STATE_UNITS,
    MothParams,
    SamplingRanges,
)
from ._shooting import ShootingSettings
from ._simulate import SimResult, Status, simulate

__version__ = "0.1.0"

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
