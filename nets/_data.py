"""Reading the foundation's HDF5 datasets for the networks.

``load_data`` uses ``moth_ocp._datasets.load_network_data`` when it is available; otherwise a
minimal reader of the same layout (datasets x0 (N, 8), u (N, 3), xf (N, 8), status (N,) int8,
attribute format="moth_ocp.dataset") with the same interface: scaled X_*/Y_* splits, scalers fitted
on the training rows, index arrays.  FAILED rows are dropped; non-finite values in usable rows are
an error.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["load_data", "NetworkData"]


@dataclass(frozen=True)
class NetworkData:
    """Scaled splits X_* (n, 10), Y_* (n, 7), scalers fitted on training rows, row indices into the file."""

    X_train: np.ndarray
    Y_train: np.ndarray
    X_val: np.ndarray
    Y_val: np.ndarray
    X_test: np.ndarray
    Y_test: np.ndarray
    x_scaler: object
    y_scaler: object
    idx_train: np.ndarray
    idx_val: np.ndarray
    idx_test: np.ndarray
    input_names: tuple
    output_names: tuple


def _fallback(path, *, test_fraction, val_fraction, max_rows, dtype, seed=0) -> NetworkData:
    import h5py

    from moth_ocp._features import INPUT_NAMES, OUTPUT_NAMES, MinMaxScaler, network_inputs, network_outputs

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such dataset: {path}")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise ValueError(f"{path}: not an HDF5 file ({e})") from None
    with f:
        if f.attrs.get("format") != "moth_ocp.dataset":
            raise ValueError(f"{path}: not a moth_ocp dataset (format={f.attrs.get('format')!r})")
        arrs = {}
        for name, ncol in (("x0", 8), ("u", 3), ("xf", 8)):
            if name not in f:
                raise ValueError(f"{path}: missing dataset '{name}'")
            a = f[name][()] if max_rows is None else f[name][: int(max_rows)]
            if a.ndim != 2 or a.shape[1] != ncol:
                raise ValueError(f"{path}: dataset '{name}' must have {ncol} columns, got shape {a.shape}")
            arrs[name] = np.asarray(a, np.float64)
        status = f["status"][: len(arrs["x0"])] if "status" in f else np.zeros(len(arrs["x0"]), np.int8)
    keep = np.flatnonzero(status != 2)
    x0, u, xf = arrs["x0"][keep], arrs["u"][keep], arrs["xf"][keep]
    for name, a in (("x0", x0), ("u", u), ("xf", xf)):
        bad = ~np.isfinite(a)
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise ValueError(
                f"{path}: non-finite '{name}' in {int(bad.any(axis=1).sum())} usable row(s), "
                f"first at row {int(keep[r])}, column {c}"
            )
    X, Y = network_inputs(x0, xf), network_outputs(u, xf)
    n = len(X)
    perm = np.random.default_rng(seed).permutation(n)
    n_test = int(round(test_fraction * n))
    n_val = int(round(val_fraction * (n - n_test)))
    te, va, tr = perm[:n_test], perm[n_test : n_test + n_val], perm[n_test + n_val :]
    if len(tr) == 0:
        raise ValueError(f"{path}: no training rows ({n} usable rows)")
    xs, ys = MinMaxScaler.fit(X[tr]), MinMaxScaler.fit(Y[tr])

    def sc(s, a):
        return s.transform(a).astype(dtype)

    return NetworkData(
        sc(xs, X[tr]),
        sc(ys, Y[tr]),
        sc(xs, X[va]),
        sc(ys, Y[va]),
        sc(xs, X[te]),
        sc(ys, Y[te]),
        xs,
        ys,
        keep[tr],
        keep[va],
        keep[te],
        INPUT_NAMES,
        OUTPUT_NAMES,
    )


def load_data(
    path,
    *,
    test_fraction: float = 0.1,
    val_fraction: float = 0.2,
    max_rows: int | None = None,
    dtype=np.float32,
):
    """Scaled network data from a dataset file (the foundation's reader when present)."""
    try:
        from moth_ocp._datasets import load_network_data
    except ImportError:
        return _fallback(
            path, test_fraction=test_fraction, val_fraction=val_fraction, max_rows=max_rows, dtype=dtype
        )
    return load_network_data(
        path, test_fraction=test_fraction, val_fraction=val_fraction, max_rows=max_rows, dtype=dtype
    )
