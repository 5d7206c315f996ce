"""Batch integration of the moth model with controls held constant.

:func:`simulate` (public), :class:`Status` and :class:`SimResult`; the CVODES reference
(``_reference.py``), the compiled Rodas4 kernel (``_rosenbrock.py`` generating C with
``_codegen.py`` and prepending it to the driver ``_rodas4.c``).

Semi-public (for the other subpackages and tests): ``fast_integrate``, ``reference_integrate``,
``compile_kernel``, ``check_batch``, the tolerance constants, ``TOLERANCE_SCALE`` (the unit of the
fast method's atol per state), ``STATUS_NAMES`` and the code generators ``sx_to_lane_c``,
``sx_to_vector_c`` (with ``VECTOR_C_PRELUDE``) and ``python_function``, imported on first use
(they load CasADi; the fast method with its kernel cached does not).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .._util import lazy_getattr
from ._reference import REFERENCE_ATOL, REFERENCE_RTOL, reference_integrate
from ._rosenbrock import FAST_ATOL, FAST_RTOL, TOLERANCE_SCALE, compile_kernel, fast_integrate
from ._simulate import check_batch, simulate
from ._types import STATUS_NAMES, SimResult, Status

if TYPE_CHECKING:
    from ._codegen import VECTOR_C_PRELUDE, python_function, sx_to_lane_c, sx_to_python, sx_to_vector_c

__getattr__ = lazy_getattr(__name__, "._codegen", ["VECTOR_C_PRELUDE", "python_function", "sx_to_lane_c",
                                                "sx_to_python", "sx_to_vector_c"])

__all__ = ["VECTOR_C_PRELUDE", "FAST_ATOL", "FAST_RTOL", "REFERENCE_ATOL", "REFERENCE_RTOL", "STATUS_NAMES",
           "TOLERANCE_SCALE",
           "SimResult", "Status", "check_batch", "compile_kernel", "fast_integrate", "python_function",
           "reference_integrate", "simulate", "sx_to_lane_c", "sx_to_python", "sx_to_vector_c"]
