"""Network inference: the sparse kernels for pruned networks (``_sparse.py``: exact compaction,
CasADi SX and CSR paths, the lane-parallel kernel)."""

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
           "layers_from_params", "network_function"]
