"""moth_ocp: optimal control of a two-ellipsoid hawkmoth model (Bustamante et al. 2022) and the
data pipeline for learning sparse neural controllers from it (Zahn et al. 2022).

Units are CGS (cm, g, s) and radians everywhere.  States are (x, xdot, y, ydot, theta, thetadot,
phi, phidot); controls are (F, alpha, tau), constant over one 0.02 s wing stroke.

The names below are re-exported from the subpackages that own them (see the README's
"Architecture"): ``model``, ``integrate``, ``ocp``, ``control`` (also as ``moth_ocp.mpc``),
``data``, ``inference``, ``study``, ``distributed``, ``service`` and ``cli``.

The subpackages load when a name of theirs is first used (``moth_ocp.simulate``, ``from moth_ocp
import DatasetSpec``), so that ``import moth_ocp`` and the ``moth-ocp`` command start quickly; type
checkers see the imports below as usual.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from ._version import __version__

if TYPE_CHECKING:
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

# public name -> the subpackage that owns it
_OWNER = {
    **dict.fromkeys(["INPUT_NAMES", "OUTPUT_NAMES", "Dataset", "DatasetSpec", "GenerateResult",
                     "MinMaxScaler", "NetworkData", "ValidationReport", "controls_from_outputs",
                     "generate_dataset", "load_network_data", "load_scalers", "network_inputs",
                     "network_outputs", "open_dataset", "sample_inputs", "save_scalers",
                     "validate_dataset"], "data"),
    **dict.fromkeys(["SimResult", "Status", "simulate"], "integrate"),
    **dict.fromkeys(["CONTROL_NAMES", "CONTROL_UNITS", "NU", "NX", "STATE_NAMES", "STATE_UNITS",
                     "MothModel", "MothParams", "SamplingRanges", "build_model"], "model"),
    **dict.fromkeys(["InverseBounds", "InverseResult", "InverseSettings", "ShootingSettings",
                     "solve_inverse"], "ocp"),
}


# the subpackages, reachable as attributes of the package (``moth_ocp.integrate.FAST_RTOL``)
_SUBPACKAGES = frozenset(["model", "integrate", "ocp", "control", "mpc", "data", "inference", "study",
                          "policy", "distributed", "service", "cli"])


def __getattr__(name: str) -> Any:
    if name in _SUBPACKAGES:
        return importlib.import_module(f".{name}", __name__)
    owner = _OWNER.get(name)
    if owner is None:
        raise AttributeError(f"module 'moth_ocp' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{owner}", __name__), name)
    globals()[name] = value  # the next lookup is a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_OWNER) | _SUBPACKAGES)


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
