"""The networks' view of a dataset: scaled (X, Y) splits (:func:`load_network_data`) and the
scaler files.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np
from numpy.typing import DTypeLike

from .._util import atomic_write
from ..integrate import Status
from ..model import CONTROL_NAMES, STATE_NAMES, MothParams, SamplingRanges
from ._features import INPUT_NAMES, OUTPUT_NAMES, MinMaxScaler, network_inputs, network_outputs
from ._hdf5 import _take_rows, open_dataset
from ._spec import (
    _READ_SLAB,
    _STATUS_NAMES,
    _int_field,
)

__all__ = ["SPLITS", "NetworkData", "save_scalers", "load_scalers", "load_network_data"]


# ---------------------------------------------------------------------------------------------
# the networks' view
# ---------------------------------------------------------------------------------------------
SPLITS = ("train", "val", "test")


@dataclass(frozen=True, eq=False)
class NetworkData:
    """Network arrays of one dataset: inputs X (n, 10), outputs Y (n, 7), scaled to [-0.5, 0.5].

    Splits (file order, FAILED rows excluded): the last ``test_fraction`` of certified rows is the
    test split; the rest is split (1 - val_fraction) : val_fraction into train and validation.
    Scalers are fitted on the training rows only.  ``idx_*`` are row indices into the file.
    """

    path: str
    X_train: np.ndarray
    Y_train: np.ndarray
    X_val: np.ndarray
    Y_val: np.ndarray
    X_test: np.ndarray
    Y_test: np.ndarray
    x_scaler: MinMaxScaler
    y_scaler: MinMaxScaler
    idx_train: np.ndarray
    idx_val: np.ndarray
    idx_test: np.ndarray
    n_rows: int  # rows of the file that were considered (max_rows or all)
    n_excluded: int  # FAILED rows left out
    params: MothParams
    ranges: SamplingRanges
    input_names: tuple = INPUT_NAMES
    output_names: tuple = OUTPUT_NAMES

    def split(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(X, Y) of "train", "val" or "test"."""
        if name not in SPLITS:
            raise ValueError(f"unknown split {name!r}; use one of {SPLITS}")
        return getattr(self, f"X_{name}"), getattr(self, f"Y_{name}")

    def raw(self, split: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Physical (x0 (n, 8), u (n, 3), xf (n, 8)) float64 of a split, read from the file."""
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; use one of {SPLITS}")
        idx = getattr(self, f"idx_{split}")
        with open_dataset(self.path) as ds:
            x0, u, xf = (_take_rows(d, idx) for d in (ds.x0, ds.u, ds.xf))
            return x0, u, xf

    def save_scalers(self, path: str | os.PathLike[str]) -> None:
        save_scalers(path, self.x_scaler, self.y_scaler)


def save_scalers(path: str | os.PathLike[str], x_scaler: MinMaxScaler, y_scaler: MinMaxScaler) -> None:
    """Write both scalers as JSON (with the column names); no pickle."""
    for name, s in (("x_scaler", x_scaler), ("y_scaler", y_scaler)):
        if not isinstance(s, MinMaxScaler):
            raise TypeError(f"save_scalers: {name} must be a MinMaxScaler, got {type(s).__name__}")
    if x_scaler.lo.size != len(INPUT_NAMES) or y_scaler.lo.size != len(OUTPUT_NAMES):
        raise ValueError(f"save_scalers: expected {len(INPUT_NAMES)} input and {len(OUTPUT_NAMES)} output "
                         f"columns, got {x_scaler.lo.size} and {y_scaler.lo.size}")
    doc = {"format": "moth_ocp.scalers", "format_version": 1,
           "x": {"names": list(INPUT_NAMES), "lo": x_scaler.lo.tolist(), "hi": x_scaler.hi.tolist()},
           "y": {"names": list(OUTPUT_NAMES), "lo": y_scaler.lo.tolist(), "hi": y_scaler.hi.tolist()}}
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise FileNotFoundError(f"directory {d} does not exist (scalers {path})")
    atomic_write(path, lambda fh: fh.write(json.dumps(doc, indent=1).encode()))


def load_scalers(path: str | os.PathLike[str]) -> tuple[MinMaxScaler, MinMaxScaler]:
    """Read scalers written by :func:`save_scalers`: (x_scaler, y_scaler)."""
    path = os.fspath(path)
    try:
        with open(path) as fh:
            doc = json.load(fh)
    except FileNotFoundError:
        raise FileNotFoundError(f"scaler file {path} does not exist") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path} is not a scaler file ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != "moth_ocp.scalers":
        raise ValueError(f"{path} is not a moth_ocp scaler file")
    out = []
    for key, names in (("x", INPUT_NAMES), ("y", OUTPUT_NAMES)):
        try:
            s = doc[key]
            if list(s["names"]) != list(names):
                raise ValueError(f"{path}: {key} columns {s['names']} differ from {list(names)}")
            out.append(MinMaxScaler(np.array(s["lo"], dtype=np.float64), np.array(s["hi"], dtype=np.float64)))
        except (KeyError, TypeError) as e:
            raise ValueError(f"{path}: malformed {key} scaler ({e})") from None
    return out[0], out[1]


def _fraction(name: str, v) -> float:
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise TypeError(f"load_network_data: {name} must be a number, got {v!r}") from None
    if not (0.0 <= v < 1.0):
        raise ValueError(f"load_network_data: {name} must be in [0, 1), got {v!r}")
    return v


def load_network_data(path: str | os.PathLike[str], *, test_fraction: float = 0.1, val_fraction: float = 0.2,
                      max_rows: int | None = None, dtype: DTypeLike = np.float32) -> NetworkData:
    """Read a dataset as the networks' scaled arrays (see :class:`NetworkData`).

    max_rows: use only the first ``max_rows`` rows of the file (None: all).  dtype: float dtype
    of X/Y.  Streams the file in slabs: peak memory is the output arrays plus a slab.
    Raises ValueError naming the row and column of a non-finite certified value.
    """
    test_fraction = _fraction("test_fraction", test_fraction)
    val_fraction = _fraction("val_fraction", val_fraction)
    dtype = np.dtype(dtype)
    if dtype.kind != "f":
        raise TypeError(f"load_network_data: dtype must be a float dtype, got {dtype}")
    with open_dataset(path) as ds:
        m = ds.n_rows if max_rows is None else min(ds.n_rows, _int_field("load_network_data", "max_rows",
                                                                       max_rows, 1))
        st = ds.status[:m]
        bad = ~np.isin(st, list(_STATUS_NAMES))
        if bad.any():
            r = int(np.flatnonzero(bad)[0])
            raise ValueError(f"{path}: row {r}: invalid status {int(st[r])}")
        cert = np.flatnonzero(st != Status.FAILED)
        M = cert.size
        n_test = int(round(M * test_fraction))
        rest = M - n_test
        n_val = int(round(rest * val_fraction))
        n_train = rest - n_val
        if n_train < 1:
            raise ValueError(f"{path}: no training rows ({M} certified rows of {m}, test_fraction "
                             f"{test_fraction}, val_fraction {val_fraction})")

        def features(s, e):
            sel = cert[np.searchsorted(cert, s):np.searchsorted(cert, e)]
            x0, u, xf = ds.x0[s:e], ds.u[s:e], ds.xf[s:e]
            loc = sel - s
            x0, u, xf = x0[loc], u[loc], xf[loc]
            for name, a in (("x0", x0), ("u", u), ("xf", xf)):
                nf = ~np.isfinite(a)
                if nf.any():
                    r, c = np.argwhere(nf)[0]
                    cname = (CONTROL_NAMES if name == "u" else STATE_NAMES)[c]
                    raise ValueError(f"{path}: row {int(sel[r])}, {name} column {c} ({cname}): non-finite "
                                     f"value {float(a[r, c])!r} on a certified row")
            return sel, network_inputs(x0, xf), network_outputs(u, xf)

        # pass 1: fit the scalers on the training rows only
        end_train = int(cert[n_train - 1]) + 1
        xlo, xhi = np.full(len(INPUT_NAMES), np.inf), np.full(len(INPUT_NAMES), -np.inf)
        ylo, yhi = np.full(len(OUTPUT_NAMES), np.inf), np.full(len(OUTPUT_NAMES), -np.inf)
        for s in range(0, end_train, _READ_SLAB):
            sel, X, Y = features(s, min(end_train, s + _READ_SLAB))
            if sel.size:
                xlo, xhi = np.minimum(xlo, X.min(0)), np.maximum(xhi, X.max(0))
                ylo, yhi = np.minimum(ylo, Y.min(0)), np.maximum(yhi, Y.max(0))
        xs, ys = MinMaxScaler(xlo, xhi), MinMaxScaler(ylo, yhi)

        # pass 2: scale everything into (train | val | test) arrays
        Xall = np.empty((M, len(INPUT_NAMES)), dtype=dtype)
        Yall = np.empty((M, len(OUTPUT_NAMES)), dtype=dtype)
        pos = 0
        for s in range(0, m, _READ_SLAB):
            sel, X, Y = features(s, min(m, s + _READ_SLAB))
            k = sel.size
            Xall[pos:pos + k] = xs.transform(X)
            Yall[pos:pos + k] = ys.transform(Y)
            pos += k
        assert pos == M
        a, b = n_train, rest
        return NetworkData(
            path=os.fspath(path), X_train=Xall[:a], Y_train=Yall[:a], X_val=Xall[a:b], Y_val=Yall[a:b],
            X_test=Xall[b:], Y_test=Yall[b:], x_scaler=xs, y_scaler=ys, idx_train=cert[:a],
            idx_val=cert[a:b], idx_test=cert[b:], n_rows=m, n_excluded=int(m - M), params=ds.params,
            ranges=ds.ranges)
