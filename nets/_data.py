"""Reading the foundation's HDF5 datasets for the networks.

``load_data`` is :func:`moth_ocp.load_network_data` (scaled X_* (n, 10) / Y_* (n, 7) splits,
scalers fitted on the training rows only, row indices into the file; FAILED rows excluded and
counted; non-finite values in usable rows are an error naming row and column).
"""

from __future__ import annotations

import numpy as np

from moth_ocp._datasets import NetworkData, load_network_data

__all__ = ["load_data", "NetworkData"]


def load_data(path, *, test_fraction: float = 0.1, val_fraction: float = 0.2,
              max_rows: int | None = None, dtype=np.float32) -> NetworkData:
    """Scaled network data from a dataset file (see :func:`moth_ocp.load_network_data`)."""
    return load_network_data(path, test_fraction=test_fraction, val_fraction=val_fraction,
                             max_rows=max_rows, dtype=dtype)
