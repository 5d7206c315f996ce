"""The moth model: parameters (:class:`MothParams`, Table S1/S2), the sampling box
(:class:`SamplingRanges`, Table S3), the state/control layout and the equations (:func:`build_model`).

The equations (``MothModel``, ``build_model``, ``equations``) load CasADi, so they are imported on
first use: a process that only needs the parameters and the layout (``moth-ocp generate`` with its
kernel cached) never loads CasADi."""

from __future__ import annotations

from typing import TYPE_CHECKING

from .._util import lazy_getattr
from ._layout import (
    CONTROL_NAMES,
    CONTROL_UNITS,
    NU,
    NX,
    POSITION_INDEX,
    POSITION_NAMES,
    POSITION_UNITS,
    STATE_NAMES,
    STATE_UNITS,
    VELOCITY_INDEX,
)
from ._params import MothParams, SamplingRanges

if TYPE_CHECKING:
    from ._model import MothModel, build_model, equations

__getattr__ = lazy_getattr(__name__, "._model", ["MothModel", "build_model", "equations"])

__all__ = ["CONTROL_NAMES", "CONTROL_UNITS", "NU", "NX", "POSITION_INDEX", "POSITION_NAMES", "POSITION_UNITS",
           "STATE_NAMES", "STATE_UNITS", "VELOCITY_INDEX", "MothModel", "MothParams", "SamplingRanges",
           "build_model", "equations"]
