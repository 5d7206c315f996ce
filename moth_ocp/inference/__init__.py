"""Network inference: the sparse kernels for pruned networks (``_sparse.py``: exact compaction,
CasADi SX and CSR paths, the lane-parallel kernel), the float64 reference forward pass
(:func:`dense_forward`) and the scalers stored with networks (``_predictor.py``)."""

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

__all__ = ["LaneKernel", "SparseConfig", "SparseNetwork", "compact_layers", "dense_forward",
           "layers_from_params", "network_function", "scalers_from_meta"]
