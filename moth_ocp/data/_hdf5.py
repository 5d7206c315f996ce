"""Reading and validating dataset files (:func:`open_dataset`, :func:`validate_dataset`).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ..integrate import Status, simulate
from ..model import CONTROL_NAMES, STATE_NAMES, MothParams, SamplingRanges
from ._spec import (
    _DATASETS,
    _READ_SLAB,
    _STATUS_NAMES,
    FORMAT,
    FORMAT_VERSION,
    SAMPLER,
    SAMPLING_BLOCK,
    _bounds,
    _int_field,
    sample_inputs,
)

if TYPE_CHECKING:  # h5py loads on first use (see _convention)
    import h5py

__all__ = ["Dataset", "ValidationReport", "open_dataset", "validate_dataset", "_take_rows"]


# ---------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------
def _attr_str(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


class Dataset:
    """An open dataset file (read-only).  ``x0``, ``u``, ``xf``, ``status`` are h5py datasets (lazy).

    Attributes: path, n_rows, seed, params (MothParams), ranges (SamplingRanges), method, rtol, atol,
    package_version, attrs (all root attributes, decoded).  Use as a context manager or call close().
    """

    def __init__(self, path: str, f: h5py.File):
        self.path = path
        self._f = f
        self.attrs = {k: (_attr_str(v) if isinstance(v, (bytes, str)) else v) for k, v in f.attrs.items()}
        self.x0, self.u, self.xf, self.status = f["x0"], f["u"], f["xf"], f["status"]
        a = self.attrs
        self.n_rows = int(a["n_rows"])
        self.seed = int(a["seed"])
        self.params = MothParams.from_dict(json.loads(a["params"]))
        self.ranges = SamplingRanges.from_dict(json.loads(a["ranges"]))
        self.method = str(a["method"])
        self.rtol, self.atol = float(a["rtol"]), float(a["atol"])
        self.package_version = str(a["package_version"])

    def identity(self) -> dict:
        return {"format": FORMAT, "format_version": int(self.attrs["format_version"]),
                "package_version": self.package_version, "n_rows": self.n_rows, "seed": self.seed,
                "params": self.params.to_dict(), "ranges": self.ranges.to_dict(), "method": self.method,
                "rtol": self.rtol, "atol": self.atol,
                "atol_scale": [float(v) for v in np.atleast_1d(self.attrs.get("atol_scale", []))],
                "sampler": str(self.attrs.get("sampler")),
                "sampling_block": int(self.attrs.get("sampling_block", -1)),
                "horizon_s": float(self.attrs["horizon_s"])}

    def status_counts(self) -> dict:
        """{'OK': n, 'FALLBACK': n, 'FAILED': n} counted from the status column."""
        counts = np.zeros(3, dtype=np.int64)
        for s in range(0, self.n_rows, _READ_SLAB):
            st = self.status[s:s + _READ_SLAB]
            counts += np.bincount(np.clip(st, 0, int(Status.FAILED)).astype(np.int64), minlength=3)[:3]
        return {_STATUS_NAMES[c]: int(counts[c]) for c in range(3)}

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> Dataset:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Dataset({self.path!r}, n_rows={self.n_rows}, seed={self.seed}, method={self.method!r})"


def open_dataset(path: str | os.PathLike[str]) -> Dataset:
    """Open and check (format, attributes, dataset names, shapes, dtypes) a dataset file; lazy arrays.

    Raises FileNotFoundError, or ValueError naming what is wrong for an unreadable or foreign file.
    Contents (finiteness, status values) are checked by :func:`validate_dataset`.
    """
    import h5py

    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"dataset {path} does not exist")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise ValueError(f"{path} is not a readable HDF5 file ({e})") from None
    try:
        fmt = _attr_str(f.attrs.get("format", ""))
        if fmt != FORMAT:
            raise ValueError(f"{path} is not a moth_ocp dataset (format attribute {fmt or 'missing'!r}, "
                             f"expected {FORMAT!r})")
        ver = f.attrs.get("format_version")
        if ver is None or int(ver) != FORMAT_VERSION:
            raise ValueError(f"{path}: unsupported format_version {ver!r} (this reader: {FORMAT_VERSION})")
        missing = [k for k in (*_DATASETS, "status") if k not in f or not isinstance(f[k], h5py.Dataset)]
        if missing:
            raise ValueError(f"{path}: missing dataset(s) {missing}")
        needed = ("n_rows", "seed", "params", "ranges", "method", "rtol", "atol", "package_version",
                  "horizon_s")
        miss_attrs = [k for k in needed if k not in f.attrs]
        if miss_attrs:
            raise ValueError(f"{path}: missing attribute(s) {miss_attrs}")
        n = int(f.attrs["n_rows"])
        for k, c in _DATASETS.items():
            if f[k].shape != (n, c):
                raise ValueError(f"{path}: dataset {k!r} has shape {f[k].shape}, expected ({n}, {c})")
            if f[k].dtype != np.float64:
                raise ValueError(f"{path}: dataset {k!r} has dtype {f[k].dtype}, expected float64")
        if f["status"].shape != (n,) or f["status"].dtype != np.int8:
            raise ValueError(f"{path}: dataset 'status' has shape {f['status'].shape} dtype "
                             f"{f['status'].dtype}, expected ({n},) int8")
        try:
            return Dataset(path, f)
        except (KeyError, TypeError, json.JSONDecodeError) as e:
            raise ValueError(f"{path}: malformed attributes ({e})") from None
    except BaseException:
        f.close()
        raise


# ---------------------------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------------------------
@dataclass
class ValidationReport:
    """Result of :func:`validate_dataset`.  ``ok`` is False when ``problems`` is not empty."""

    path: str
    n_rows: int = 0
    counts: dict = field(default_factory=dict)
    column_min: dict = field(default_factory=dict)  # "x0.xdot" -> min over certified rows
    column_max: dict = field(default_factory=dict)
    checked_rows: int = 0
    max_scaled_error: float | None = None
    scaled_error: dict = field(default_factory=dict)  # state name -> max scaled error
    inputs_checked: bool = False
    problems: list = field(default_factory=list)
    attrs: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems

    def summary(self) -> str:
        a = self.attrs
        lines = [f"{self.path}: {'OK' if self.ok else 'INVALID'}",
                 f"  rows: {self.n_rows}   status: " + ", ".join(f"{k} {v}" for k, v in self.counts.items())]
        if a:
            lines.append(f"  seed {a.get('seed')}, method {a.get('method')} (rtol {a.get('rtol')}, "
                         f"atol {a.get('atol')}), moth_ocp {a.get('package_version')}")
        if self.column_min:
            lines.append("  column ranges over certified rows:")
            for k in self.column_min:
                lines.append(f"    {k:<14s} {self.column_min[k]: .6g} .. {self.column_max[k]: .6g}")
        if self.inputs_checked:
            lines.append("  inputs regenerated from the seed: identical")
        if self.checked_rows:
            lines.append(f"  re-integrated {self.checked_rows} rows with the reference: max scaled error "
                         f"{self.max_scaled_error:.3g}")
        for p in self.problems:
            lines.append(f"  problem: {p}")
        return "\n".join(lines)


def validate_dataset(path: str | os.PathLike[str], *, check_rows: int = 0, check_seed: int = 0,
                     tol: float = 1e-6, check_inputs: bool = True,
                     workers: int | None = None) -> ValidationReport:
    """Check a dataset file thoroughly (streaming; memory bounded).

    Checks the format (:func:`open_dataset`), status values and counts, finiteness of x0/u
    everywhere and of xf on certified rows, inputs inside the recorded sampling box, that the inputs
    are the seed's sample (``check_inputs``, when the file's sampler is ours), and optionally
    re-integrates ``check_rows`` random certified rows with the reference integrator: the max
    error per state, scaled by that state's largest magnitude in the sample, must be <= ``tol``.
    Raises (FileNotFoundError/ValueError) only when the file cannot be opened as a dataset;
    content problems are listed in the report.
    """
    check_rows = _int_field("validate_dataset", "check_rows", check_rows, 0)
    rep = ValidationReport(path=os.fspath(path))
    with open_dataset(path) as ds:
        rep.attrs = {k: ds.attrs[k] for k in ("seed", "method", "rtol", "atol", "package_version")}
        n = rep.n_rows = ds.n_rows
        lo, hi = _bounds(ds.ranges)
        ours = (ds.attrs.get("sampler") == SAMPLER
                and int(ds.attrs.get("sampling_block", -1)) == SAMPLING_BLOCK)
        cols = [f"x0.{s}" for s in STATE_NAMES] + [f"u.{c}" for c in CONTROL_NAMES] + \
               [f"xf.{s}" for s in STATE_NAMES]
        cmin = np.full(len(cols), np.inf)
        cmax = np.full(len(cols), -np.inf)
        counts = np.zeros(3, dtype=np.int64)

        def problem(msg):
            if len(rep.problems) < 20:
                rep.problems.append(msg)

        for s in range(0, n, _READ_SLAB):
            e = min(n, s + _READ_SLAB)
            x0, u, xf, st = ds.x0[s:e], ds.u[s:e], ds.xf[s:e], ds.status[s:e]
            bad = ~np.isin(st, list(_STATUS_NAMES))
            if bad.any():
                r = int(np.flatnonzero(bad)[0])
                problem(f"row {s + r}: invalid status {int(st[r])} ({int(bad.sum())} such rows in "
                        f"{s}..{e - 1})")
            counts += np.bincount(np.clip(st, 0, int(Status.FAILED)).astype(np.int64), minlength=3)[:3]
            inp = np.concatenate([x0, u], axis=1)
            nonfin = ~np.isfinite(inp)
            if nonfin.any():
                r, c = np.argwhere(nonfin)[0]
                problem(f"row {s + r}, column {cols[c]}: non-finite input {inp[r, c]!r}")
            outside = (inp < lo) | (inp > hi)
            if outside.any():
                r, c = np.argwhere(outside)[0]
                problem(f"row {s + r}, column {cols[c]}: input {inp[r, c]!r} outside the sampling range "
                        f"[{lo[c]}, {hi[c]}]")
            cert = (st != Status.FAILED) & ~bad
            nf = ~np.isfinite(xf) & cert[:, None]
            if nf.any():
                r, c = np.argwhere(nf)[0]
                problem(f"row {s + r}, column {cols[11 + c]}: non-finite final state on a certified row "
                        f"(status {_STATUS_NAMES.get(int(st[r]))})")
            if check_inputs and ours:
                rx0, ru = sample_inputs(ds.seed, ds.ranges, s, e)
                if not (np.array_equal(rx0, x0) and np.array_equal(ru, u)):
                    r = int(np.flatnonzero(np.any(rx0 != x0, axis=1) | np.any(ru != u, axis=1))[0])
                    problem(f"row {s + r}: inputs differ from the seed's sample")
            if cert.any():
                allc = np.concatenate([inp, xf], axis=1)[cert]
                with np.errstate(invalid="ignore"):
                    cmin = np.fmin(cmin, np.nanmin(np.where(np.isfinite(allc), allc, np.nan), axis=0))
                    cmax = np.fmax(cmax, np.nanmax(np.where(np.isfinite(allc), allc, np.nan), axis=0))
        rep.inputs_checked = check_inputs and ours and not any("seed's sample" in p for p in rep.problems)
        rep.counts = {_STATUS_NAMES[c]: int(counts[c]) for c in range(3)}
        stored = ds.attrs.get("status_counts")
        if stored is not None and json.loads(stored) != rep.counts:
            problem(f"status_counts attribute {stored} disagrees with the status column {rep.counts}")
        for i, c in enumerate(cols):
            if np.isfinite(cmin[i]):
                rep.column_min[c], rep.column_max[c] = float(cmin[i]), float(cmax[i])

        if check_rows:
            st_all = ds.status[:]
            cert_idx = np.flatnonzero(st_all != Status.FAILED)
            if cert_idx.size:
                rng = np.random.default_rng(check_seed)
                pick = np.sort(rng.choice(cert_idx, size=min(check_rows, cert_idx.size), replace=False))
                x0, u, xf = (_take_rows(d, pick) for d in (ds.x0, ds.u, ds.xf))
                sim = simulate(x0, u, params=ds.params, method="reference", workers=workers)
                okr = sim.status != Status.FAILED
                if not okr.all():
                    problem(f"the reference could not certify {int((~okr).sum())} of the re-checked rows "
                            f"(first: row {int(pick[~okr][0])})")
                if okr.any():
                    ref, got = sim.xf[okr], xf[okr]
                    scale = np.maximum(np.abs(ref).max(axis=0), 1e-300)
                    err = (np.abs(got - ref) / scale).max(axis=0)
                    rep.scaled_error = {s: float(v) for s, v in zip(STATE_NAMES, err, strict=True)}
                    rep.max_scaled_error = float(err.max())
                    rep.checked_rows = int(okr.sum())
                    if rep.max_scaled_error > tol:
                        j = int(np.argmax(err))
                        row = int(pick[okr][np.argmax(np.abs(got[:, j] - ref[:, j]))])
                        problem(f"re-integration: max scaled error {rep.max_scaled_error:.3g} > tol {tol:g} "
                                f"(state {STATE_NAMES[j]}, row {row})")
    return rep


def _take_rows(ds, idx: np.ndarray) -> np.ndarray:
    """Rows ``idx`` (sorted) of an h5py dataset, read slab by slab (fast for dense or sparse picks)."""
    idx = np.asarray(idx, dtype=np.int64)
    out = np.empty((idx.size,) + ds.shape[1:], dtype=ds.dtype)
    if idx.size == 0:
        return out
    if np.any(np.diff(idx) < 0):
        raise ValueError("_take_rows: indices must be sorted")
    pos = 0
    start = int(idx[0])
    while pos < idx.size:
        start = int(idx[pos])
        stop = min(start + _READ_SLAB, ds.shape[0])
        k = int(np.searchsorted(idx, stop, side="left"))
        slab = ds[start:stop]
        out[pos:k] = slab[idx[pos:k] - start]
        pos = k
    return out
