"""The moth model: parameters (:class:`MothParams`, Table S1/S2), the sampling box
(:class:`SamplingRanges`, Table S3), the state/control layout and the equations (:func:`build_model`)."""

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
from ._model import MothModel, build_model, equations
from ._params import MothParams, SamplingRanges

__all__ = ["CONTROL_NAMES", "CONTROL_UNITS", "NU", "NX", "POSITION_INDEX", "POSITION_NAMES", "POSITION_UNITS",
           "STATE_NAMES", "STATE_UNITS", "VELOCITY_INDEX", "MothModel", "MothParams", "SamplingRanges",
           "build_model", "equations"]
