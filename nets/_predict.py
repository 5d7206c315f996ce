"""One public predictor: physical inputs -> physical outputs, with the scalers stored in the file.

A networks file (``nets.save_networks``) is loadable by :func:`load_predictors` when it carries
the min-max scalers of its training data: the arrays ``scaler_x_lo``, ``scaler_x_hi`` (inputs, one
per column) and ``scaler_y_lo``, ``scaler_y_hi`` (outputs), written by ``save_networks(...,
scalers=...)``, or (older files, e.g. ``moth-ocp train`` output) the JSON ``{"lo": [...], "hi":
[...]}`` under ``meta["data"]["x_scaler"]`` / ``["y_scaler"]`` (the format of
``moth_ocp.MinMaxScaler.to_json``).  Scaling is the paper's: column-wise (v - lo) / (hi - lo) - 0.5
(a constant column, hi == lo, uses a span of 1).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ._io import load_networks, mlp_from_meta
from ._mlp import MLPParams

__all__ = ["Predictor", "load_predictors", "PAPER_INPUT_NAMES", "PAPER_OUTPUT_NAMES", "scalers_from"]

# the paper's order (Zahn et al. 2022; moth_ocp.INPUT_NAMES / OUTPUT_NAMES)
PAPER_INPUT_NAMES = (
    "xdot_i",
    "ydot_i",
    "phi_i",
    "theta_i",
    "phidot_i",
    "thetadot_i",
    "x_f",
    "y_f",
    "phi_f",
    "theta_f",
)
PAPER_OUTPUT_NAMES = ("Fx", "Fy", "tau", "xdot_f", "ydot_f", "phidot_f", "thetadot_f")

_ACT = {"tanh": np.tanh, "arctan": np.arctan}


def scalers_from(x_scaler: Any, y_scaler: Any) -> dict:
    """{"x_lo", "x_hi", "y_lo", "y_hi"} float64 arrays from scaler objects (anything with .lo/.hi,
    e.g. moth_ocp.MinMaxScaler) or dicts {"lo": ..., "hi": ...}; for ``save_networks(scalers=)``."""

    def get(s, k):
        return np.asarray(s[k] if isinstance(s, dict) else getattr(s, k), np.float64).ravel()

    return {
        "x_lo": get(x_scaler, "lo"),
        "x_hi": get(x_scaler, "hi"),
        "y_lo": get(y_scaler, "lo"),
        "y_hi": get(y_scaler, "hi"),
    }


def _span(lo, hi):
    s = hi - lo
    return np.where(s > 0, s, 1.0)


class Predictor:
    """One network with its scalers.

    predict(X): physical inputs (N, 10) in the paper's input order (``input_names``) -> physical
        outputs (N, 7) in ``output_names`` order (float64).
    loss(X, Y): the paper's loss on physical inputs/outputs: the mean over outputs of the MSE in
        scaled units ([-0.5, 0.5] on the training range).
    sparsity: fraction of weights pruned (weight matrices only; biases are not counted).
    dtype: the arithmetic of the forward pass: "float32" (the default: the precision the networks
        were trained and evaluated in, so :meth:`loss` reproduces the training figures) or
        "float64" (the stored float32 weights evaluated in double, e.g. for a service whose answers
        should not carry float32 rounding).
    """

    def __init__(
        self,
        params: MLPParams,
        masks: MLPParams,
        activation: str,
        scalers: dict,
        input_names: Sequence[str] = PAPER_INPUT_NAMES,
        output_names: Sequence[str] = PAPER_OUTPUT_NAMES,
        meta: dict | None = None,
        dtype: str = "float32",
    ):
        if activation not in _ACT:
            raise ValueError(f"Predictor: unknown activation {activation!r}")
        if dtype not in ("float32", "float64"):
            raise ValueError(f"Predictor: dtype must be 'float32' or 'float64', got {dtype!r}")
        self.dtype = np.dtype(dtype)
        ws = [
            np.asarray(np.asarray(w, np.float32) * np.asarray(m, np.float32), self.dtype)
            for w, m in zip(params.weights, masks.weights, strict=True)
        ]
        bs = [
            np.asarray(np.asarray(b, np.float32) * np.asarray(m, np.float32), self.dtype)
            for b, m in zip(params.biases, masks.biases, strict=True)
        ]
        self.weights, self.biases = ws, bs
        self.masks = [np.asarray(m) > 0 for m in masks.weights]
        self.activation = activation
        self.n_in, self.n_out = ws[0].shape[0], ws[-1].shape[1]
        sc = {k: np.asarray(scalers[k], np.float64).ravel() for k in ("x_lo", "x_hi", "y_lo", "y_hi")}
        if sc["x_lo"].shape != (self.n_in,) or sc["x_hi"].shape != (self.n_in,):
            raise ValueError(f"Predictor: input scaler needs {self.n_in} columns, got {sc['x_lo'].shape}")
        if sc["y_lo"].shape != (self.n_out,) or sc["y_hi"].shape != (self.n_out,):
            raise ValueError(f"Predictor: output scaler needs {self.n_out} columns, got {sc['y_lo'].shape}")
        if not all(np.isfinite(v).all() for v in sc.values()):
            raise ValueError("Predictor: scaler lo/hi must be finite")
        self.scalers = sc
        self._xspan = _span(sc["x_lo"], sc["x_hi"])
        self._yspan = _span(sc["y_lo"], sc["y_hi"])
        self.input_names = tuple(input_names)[: self.n_in]
        self.output_names = tuple(output_names)[: self.n_out]
        self.meta = dict(meta or {})

    @property
    def sparsity(self) -> float:
        total = sum(m.size for m in self.masks)
        return 1.0 - sum(int(m.sum()) for m in self.masks) / total

    @property
    def layer_remaining(self) -> list[int]:
        return [int(m.sum()) for m in self.masks]

    def _check(self, a, name: str, ncol: int, names) -> np.ndarray:
        a = np.asarray(a, np.float64)
        if a.ndim == 1 and a.shape[0] == ncol:
            a = a[None, :]
        if a.ndim != 2 or a.shape[1] != ncol:
            raise ValueError(f"{name}: expected shape (N, {ncol}) ({', '.join(names)}), got {a.shape}")
        bad = ~np.isfinite(a)
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise ValueError(
                f"{name}: non-finite value {float(a[r, c])!r} at row {r}, column {c} ({names[c]}); "
                f"{int(bad.any(axis=1).sum())} bad row(s)"
            )
        return a

    def _forward_scaled(self, xs: np.ndarray, chunk: int = 65536) -> np.ndarray:
        act = _ACT[self.activation]
        out = np.empty((len(xs), self.n_out), self.dtype)
        for s in range(0, len(xs), chunk):
            h = xs[s : s + chunk].astype(self.dtype)
            for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
                h = h @ w + b
                if i < len(self.weights) - 1:
                    h = act(h)
            out[s : s + chunk] = h
        return out

    def predict_scaled(self, X: ArrayLike) -> np.ndarray:
        """Physical inputs (N, 10) -> scaled outputs (N, 7) (in ``dtype``)."""
        X = self._check(X, "X", self.n_in, self.input_names)
        return self._forward_scaled((X - self.scalers["x_lo"]) / self._xspan - 0.5)

    def scale_outputs(self, Y: ArrayLike) -> np.ndarray:
        """Physical outputs (N, 7) -> this network's scaled units ([-0.5, 0.5] on the training
        range; float64), the units of :meth:`loss` and :meth:`predict_scaled`."""
        Y = self._check(Y, "Y", self.n_out, self.output_names)
        return (Y - self.scalers["y_lo"]) / self._yspan - 0.5

    def predict(self, X: ArrayLike) -> np.ndarray:
        """Physical inputs (N, 10) -> physical outputs (N, 7) (float64)."""
        ys = self.predict_scaled(X).astype(np.float64)
        return (ys + 0.5) * self._yspan + self.scalers["y_lo"]

    def loss(self, X: ArrayLike, Y: ArrayLike) -> float:
        """The paper's scaled MSE (mean over outputs) on physical inputs X (N, 10) and outputs Y (N, 7)."""
        Y = self._check(Y, "Y", self.n_out, self.output_names)
        ys = self.predict_scaled(X).astype(np.float64)
        if len(ys) != len(Y):
            raise ValueError(f"X and Y differ in rows: {len(ys)} vs {len(Y)}")
        return float(np.mean((ys - self.scale_outputs(Y)) ** 2))

    def __repr__(self) -> str:
        return (
            f"Predictor({'-'.join(str(w.shape[0]) for w in self.weights)}-{self.n_out}, "
            f"{self.activation}, sparsity {self.sparsity:.3f})"
        )


def _scalers_of(get: dict, meta: dict, path) -> dict:
    keys = ("x_lo", "x_hi", "y_lo", "y_hi")
    if all(f"scaler_{k}" in get for k in keys):
        return {k: get[f"scaler_{k}"] for k in keys}
    data = meta.get("data") or {}
    xs, ys = meta.get("x_scaler") or data.get("x_scaler"), meta.get("y_scaler") or data.get("y_scaler")
    if isinstance(xs, str):
        import json

        xs, ys = json.loads(xs), json.loads(str(ys))
    if isinstance(xs, dict) and isinstance(ys, dict) and "lo" in xs and "lo" in ys:
        return scalers_from(xs, ys)
    raise ValueError(
        f"{path}: no scalers stored (arrays scaler_x_lo ... or meta data.x_scaler/y_scaler); "
        "save the networks with save_networks(..., scalers=nets.scalers_from(xs, ys))"
    )


def load_predictors(path: str | os.PathLike[str], dtype: str = "float32") -> list[Predictor]:
    """All networks of a networks file (.npz/.h5, ``nets.save_networks``) as :class:`Predictor` s
    (forward pass in ``dtype``, see :class:`Predictor`)."""
    path = Path(path)
    params, masks, meta, extra = load_networks(path, with_extra=True)
    mlp = mlp_from_meta(meta)
    get = {f"scaler_{k[7:]}": v for k, v in extra.items() if k.startswith("scaler_")}
    get.update(_raw_scalers(path))
    sc = _scalers_of(get, meta, path)
    data = meta.get("data") or {}
    in_names = meta.get("input_names") or data.get("input_names") or PAPER_INPUT_NAMES
    out_names = meta.get("output_names") or data.get("output_names") or PAPER_OUTPUT_NAMES
    P = params.weights[0].shape[0]
    per = meta.get("per_network") or {}
    out = []
    for j in range(P):
        pj = MLPParams(tuple(w[j] for w in params.weights), tuple(b[j] for b in params.biases))
        mj = MLPParams(tuple(m[j] for m in masks.weights), tuple(m[j] for m in masks.biases))
        mj_meta = {k: v[j] for k, v in per.items() if isinstance(v, list) and len(v) == P}
        out.append(Predictor(pj, mj, mlp.activation, sc, in_names, out_names, mj_meta, dtype))
    return out


def _raw_scalers(path) -> dict:
    """scaler_* arrays stored at the top level of the file (save_networks(scalers=...))."""
    out = {}
    if path.suffix.lower() in (".h5", ".hdf5"):
        import h5py

        with h5py.File(path, "r") as f:
            for k in f.keys():
                if k.startswith("scaler_"):
                    out[k] = f[k][()]
    else:
        with np.load(path, allow_pickle=False) as z:
            for k in z.files:
                if k.startswith("scaler_"):
                    out[k] = z[k]
    return out
