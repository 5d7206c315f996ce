"""Saving and loading networks and pruning runs: HDF5 or npz, never pickle.

Networks file (``save_networks``; ``.h5``/``.hdf5`` or ``.npz``), P stacked networks with L layers:
    W{i} (P, n_in, n_out) float32, b{i} (P, n_out) float32, i = 0 .. L-1
    mask_W{i} (P, n_in, n_out) bool, mask_b{i} (P, n_out) bool
    meta: JSON text (HDF5 attribute "meta"; npz 0-d unicode array "meta"), holding at least
        "mlp" (MLPConfig fields) and whatever the writer adds (seeds, network ids, losses, scalers)
    optional scaler_x_lo, scaler_x_hi (n_in,), scaler_y_lo, scaler_y_hi (n_out,) float64: the
        min-max scalers of the training data (``nets.load_predictors`` needs them or meta scalers)
    format: "nets.networks" (HDF5 attribute / npz entry), version 1

Run file (``RunWriter``; one pruning sequence of P networks over L levels, level 0 dense), HDF5:
    attrs: format="nets.run", version=1, complete=True once finished, meta (JSON: configs, data, ids)
    sparsity (L,) float64; network_id (P,) int64
    loss/train, loss/val, loss/test (P, L) float64 on the whole splits; n_batches (P, L) int64;
    stopped (P, L) bool (early-stopped at that level)
    batch_loss/level_{l:02d} (n_l, P) float32 training batch losses, NaN after a network stopped
    when weights are stored: weights/W{i} (P, L, n_in, n_out) float32, weights/b{i} (P, L, n_out),
    masks/W{i} (P, L, n_in, n_out) bool, masks/b{i} (P, L, n_out) bool  (gzip, chunk per net+level)
A run file is written under a temporary name and renamed into place when complete (atomic).
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import h5py
import numpy as np
from numpy.typing import ArrayLike

from ._mlp import MLPConfig, MLPParams

if TYPE_CHECKING:
    from ._sequence import SequenceResult

__all__ = ["save_networks", "load_networks", "RunData", "RunWriter", "read_run", "read_level",
           "mlp_from_meta"]

NETWORKS_FORMAT = "nets.networks"
RUN_FORMAT = "nets.run"


def _temp_for(path: Path, suffix: str = ".tmp") -> Path:
    """A fresh temp file for ``path`` in its directory (mkstemp: O_EXCL, random name, never a planted
    symlink); the caller writes it, renames it onto ``path`` or removes it on failure."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    return Path(tmp)


def _file_mode() -> int:
    """0644 less the umask: the mode of an ordinary new file (mkstemp makes the temp file 0600)."""
    m = os.umask(0o022)
    os.umask(m)
    return 0o644 & ~m


def _is_h5(path) -> bool:
    return Path(path).suffix.lower() in (".h5", ".hdf5")


def mlp_from_meta(meta: dict) -> MLPConfig:
    try:
        d = dict(meta["mlp"])
        d["sizes"] = tuple(d["sizes"])
        return MLPConfig(**d)
    except (KeyError, TypeError) as e:
        raise ValueError(f"file metadata lacks a valid 'mlp' entry ({e})") from None


def save_networks(
    path: str | os.PathLike[str],
    params: MLPParams,
    masks: MLPParams | None = None,
    meta: dict | None = None,
    extra: dict | None = None,
    scalers: dict | None = None,
) -> Path:
    """Write P stacked networks (see module docstring); atomically (temporary name, then rename).

    extra: further numeric arrays, stored as "extra_{name}" (e.g. batch losses (n, P)).
    scalers: {"x_lo", "x_hi", "y_lo", "y_hi"} arrays (``nets.scalers_from``), stored as scaler_*.
    """
    path = Path(path)
    if not (_is_h5(path) or path.suffix.lower() == ".npz"):
        raise ValueError(f"save_networks: use a .h5/.hdf5 or .npz file name, got {path.name}")
    arrays: dict[str, np.ndarray] = {}
    for i, (w, b) in enumerate(zip(params.weights, params.biases, strict=False)):
        arrays[f"W{i}"] = np.asarray(w, np.float32)
        arrays[f"b{i}"] = np.asarray(b, np.float32)
        if masks is not None:
            arrays[f"mask_W{i}"] = np.asarray(masks.weights[i]) > 0
            arrays[f"mask_b{i}"] = np.asarray(masks.biases[i]) > 0
        else:
            arrays[f"mask_W{i}"] = np.ones(arrays[f"W{i}"].shape, bool)
            arrays[f"mask_b{i}"] = np.ones(arrays[f"b{i}"].shape, bool)
    for k, v in (extra or {}).items():
        v = np.asarray(v)
        if v.dtype.kind not in "biuf":
            raise ValueError(f"save_networks: extra array {k!r} must be numeric or bool, got {v.dtype}")
        arrays[f"extra_{k}"] = v
    if scalers is not None:
        n_in, n_out = arrays["W0"].shape[-2], arrays[f"W{len(params.weights) - 1}"].shape[-1]
        for k, n in (("x_lo", n_in), ("x_hi", n_in), ("y_lo", n_out), ("y_hi", n_out)):
            v = np.asarray(scalers[k], np.float64).ravel()
            if v.shape != (n,) or not np.isfinite(v).all():
                raise ValueError(
                    f"save_networks: scaler {k!r} must be {n} finite values, got shape {v.shape}"
                )
            arrays[f"scaler_{k}"] = v
    meta_s = json.dumps(meta or {})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_for(path, ".tmp" + path.suffix)
    try:
        if _is_h5(path):
            with h5py.File(tmp, "w") as f:
                f.attrs["format"] = NETWORKS_FORMAT
                f.attrs["version"] = 1
                f.attrs["meta"] = meta_s
                f.attrs["n_layers"] = len(params.weights)
                for k, v in arrays.items():
                    f.create_dataset(k, data=v, compression="gzip" if v.size > 4096 else None)
        else:
            with open(tmp, "wb") as fh:
                np.savez_compressed(
                    fh,
                    format=np.array(NETWORKS_FORMAT),
                    meta=np.array(meta_s),
                    n_layers=np.array(len(params.weights)),
                    **arrays,  # type: ignore[arg-type]  # numpy's stub matches **kwds against allow_pickle: bool
                )
        os.chmod(tmp, _file_mode())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def load_networks(path: str | os.PathLike[str], with_extra: bool = False) -> tuple[Any, ...]:
    """Read a networks file -> (params, masks (float32 0/1), meta) [+ extra dict].  Never unpickles."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such networks file: {path}")
    if _is_h5(path):
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != NETWORKS_FORMAT:
                raise ValueError(f"{path}: not a networks file (format={f.attrs.get('format')!r})")
            n = int(f.attrs["n_layers"])
            meta = json.loads(f.attrs["meta"])
            get = {k: f[k][()] for k in f.keys()}
    else:
        with np.load(path, allow_pickle=False) as z:
            if "format" not in z.files or str(z["format"]) != NETWORKS_FORMAT:
                raise ValueError(f"{path}: not a networks file")
            n = int(z["n_layers"])
            meta = json.loads(str(z["meta"]))
            get = {k: z[k] for k in z.files}
    try:
        params = MLPParams(tuple(get[f"W{i}"] for i in range(n)), tuple(get[f"b{i}"] for i in range(n)))
        masks = MLPParams(
            tuple(get[f"mask_W{i}"].astype(np.float32) for i in range(n)),
            tuple(get[f"mask_b{i}"].astype(np.float32) for i in range(n)),
        )
    except KeyError as e:
        raise ValueError(f"{path}: missing array {e}") from None
    if with_extra:
        return params, masks, meta, {k[6:]: v for k, v in get.items() if k.startswith("extra_")}
    return params, masks, meta


class RunWriter:
    """Writes one run file level by level (see module docstring), renamed into place by ``finish``."""

    def __init__(self, path: str | os.PathLike[str], mlp: MLPConfig, network_ids: ArrayLike,
                 sparsity: np.ndarray, *, store_weights: bool = True):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = _temp_for(self.path)
        try:
            self.f = h5py.File(self.tmp, "w")
        except BaseException:
            self.tmp.unlink(missing_ok=True)
            raise
        self.store_weights = store_weights
        ids = np.asarray(network_ids, np.int64)
        P, L = len(ids), len(sparsity)
        self.f.attrs["format"] = RUN_FORMAT
        self.f.attrs["version"] = 1
        self.f.attrs["complete"] = False
        self.f.create_dataset("sparsity", data=np.asarray(sparsity, np.float64))
        self.f.create_dataset("network_id", data=ids)
        if store_weights:
            for i, (a, b) in enumerate(mlp.weight_shapes()):
                for grp, dt in (("weights", np.float32), ("masks", bool)):
                    self.f.create_dataset(
                        f"{grp}/W{i}",
                        (P, L, a, b),
                        dtype=dt,
                        chunks=(1, 1, a, b),
                        compression="gzip",
                        compression_opts=4,
                    )
                    self.f.create_dataset(
                        f"{grp}/b{i}",
                        (P, L, b),
                        dtype=dt,
                        chunks=(1, 1, b),
                        compression="gzip",
                        compression_opts=4,
                    )

    def write_level(self, level: int, params: MLPParams, masks: MLPParams) -> None:
        """Stacked params/masks (P, ...) of one level."""
        if not self.store_weights:
            return
        for i in range(len(params.weights)):
            self.f[f"weights/W{i}"][:, level] = np.asarray(params.weights[i], np.float32)
            self.f[f"weights/b{i}"][:, level] = np.asarray(params.biases[i], np.float32)
            self.f[f"masks/W{i}"][:, level] = np.asarray(masks.weights[i]) > 0
            self.f[f"masks/b{i}"][:, level] = np.asarray(masks.biases[i]) > 0

    def finish(self, result: SequenceResult, meta: dict) -> Path:
        """Write the losses of a SequenceResult and the metadata, then rename into place."""
        f = self.f
        for k in ("train", "val", "test"):
            f.create_dataset(f"loss/{k}", data=np.asarray(getattr(result, f"{k}_loss"), np.float64))
        f.create_dataset("n_batches", data=np.asarray(result.n_batches, np.int64))
        f.create_dataset("stopped", data=np.asarray(result.stopped, bool))
        for lvl, bl in enumerate(result.batch_losses):
            f.create_dataset(
                f"batch_loss/level_{lvl:02d}", data=np.asarray(bl, np.float32), compression="gzip"
            )
        f.attrs["meta"] = json.dumps(meta)
        f.attrs["complete"] = True
        f.close()
        os.chmod(self.tmp, _file_mode())
        os.replace(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        try:
            self.f.close()
        finally:
            self.tmp.unlink(missing_ok=True)


def _open_run(path):
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such run file: {path}")
    f = h5py.File(path, "r")
    if f.attrs.get("format") != RUN_FORMAT or not bool(f.attrs.get("complete", False)):
        f.close()
        raise ValueError(f"{path}: not a complete run file")
    return f


@dataclass(frozen=True)
class RunData:
    """What :func:`read_run` reads from a run file (P networks, L = 1 + len(schedule) levels).

    sparsity (L,); network_id (P,) int; train_loss, val_loss, test_loss (P, L) float64 (NaN where
    not evaluated); n_batches (P, L) batches trained; stopped (P, L) bool early-stopped;
    batch_losses: list of L arrays (n_l, P); meta: the run's metadata dict (config, protocol, data,
    ...); has_weights: whether per-level weights and masks were stored (:func:`read_level`).
    """

    sparsity: np.ndarray
    network_id: np.ndarray
    train_loss: np.ndarray
    val_loss: np.ndarray
    test_loss: np.ndarray
    n_batches: np.ndarray
    stopped: np.ndarray
    batch_losses: list[np.ndarray]
    meta: dict[str, Any]
    has_weights: bool

    def loss(self, split: str) -> np.ndarray:
        """(P, L) losses of split "train", "val" or "test"."""
        if split not in ("train", "val", "test"):
            raise ValueError(f"unknown split {split!r}; use 'train', 'val' or 'test'")
        return getattr(self, f"{split}_loss")


def read_run(path: str | os.PathLike) -> RunData:
    """Losses and metadata of a run file, as a :class:`RunData`."""
    with _open_run(path) as f:
        g = f["batch_loss"]
        return RunData(
            sparsity=f["sparsity"][()],
            network_id=f["network_id"][()],
            train_loss=f["loss/train"][()],
            val_loss=f["loss/val"][()],
            test_loss=f["loss/test"][()],
            n_batches=f["n_batches"][()],
            stopped=f["stopped"][()],
            batch_losses=[g[k][()] for k in sorted(g.keys())],
            meta=json.loads(f.attrs["meta"]),
            has_weights="weights" in f,
        )


def read_level(path: str | os.PathLike[str], level: int,
               rows: ArrayLike | None = None) -> tuple[MLPParams, MLPParams]:
    """Stacked params and masks (float32 0/1) of one level; rows: optional sorted network rows."""
    with _open_run(path) as f:
        if "weights" not in f:
            raise ValueError(f"{path}: weights were not stored in this run")
        n = len([k for k in f["weights"].keys() if k.startswith("W")])
        sel = slice(None) if rows is None else np.asarray(rows)

        def get(name, as_mask=False):
            a = f[name][:, level]
            a = a[sel]
            return a.astype(np.float32) if as_mask else a

        params = MLPParams(
            tuple(get(f"weights/W{i}") for i in range(n)), tuple(get(f"weights/b{i}") for i in range(n))
        )
        masks = MLPParams(
            tuple(get(f"masks/W{i}", True) for i in range(n)),
            tuple(get(f"masks/b{i}", True) for i in range(n)),
        )
    return params, masks


def run_sequence_to_file(path: str | os.PathLike[str], params: MLPParams, ids, splits, mlp: MLPConfig, tc, pc,
                         meta: dict, *,
                         store_weights: bool = True, progress=None, **sequence_options):
    """:func:`nets.run_sequence` with every level written to the run file ``path`` as it finishes.

    ids: (P,) network ids; meta: JSON-able metadata stored with the run (``seconds`` is added).
    sequence_options go to ``run_sequence`` (dense_trained, eval_train).  On any error or
    interrupt the partial file is removed, so a run file on disk is always complete.
    Returns the :class:`SequenceResult`.
    """
    import time

    from ._sequence import run_sequence

    sparsity = np.array((0.0,) + tuple(pc.schedule))
    writer = RunWriter(path, mlp, ids, sparsity, store_weights=store_weights)
    t0 = time.time()
    try:
        res = run_sequence(params, splits, mlp, tc, pc, on_level=writer.write_level, progress=progress,
                           **sequence_options)
        writer.finish(res, dict(meta, seconds=time.time() - t0))
    except BaseException:
        writer.abort()
        raise
    return res

