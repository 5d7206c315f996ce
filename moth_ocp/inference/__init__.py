"""Network inference: the sparse kernels for pruned networks (``_sparse.py``: exact compaction,
CasADi SX and CSR paths, the lane-parallel kernel), ``_blocked.py`` + ``_kernels.c`` (the batched
kernel with batch as the inner dimension, and the one-call single query), ``_export.py`` (the C99
source of one network), ``_export_file.py`` (``moth-ocp export-c``), the float64 reference
forward pass (:func:`dense_forward`) and the scalers stored with networks (``_predictor.py``)."""

from ._blocked import BlockedKernel, thorough_swaps, window_order
from ._export import network_c_source
from ._export_file import export_network_c
from ._predictor import scalers_from_meta
from ._sparse import (
    LaneKernel,
    SparseConfig,
    SparseNetwork,
    compact_layers,
    dense_forward,
    layers_from_params,
    network_function,
)

__all__ = ["BlockedKernel", "export_network_c", "network_c_source", "LaneKernel", "SparseConfig",
           "SparseNetwork", "compact_layers", "dense_forward", "layers_from_params", "network_function",
           "scalers_from_meta", "thorough_swaps", "window_order"]
