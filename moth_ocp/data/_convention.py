"""One convention for the HDF5 files moth_ocp writes (datasets, closed-loop runs):

* file attributes ``format`` and ``format_version``, the ``package_version``, the model ``params`` (JSON),
  the ``settings`` (JSON), the ``command`` that made it and, where there is one, the ``source``
  file's identity (name and SHA-256);
* on every array ``units`` (a string, or one per column) and, for tables, ``columns``;
* HDF5 dimension scales, so xarray (``engine="h5netcdf"``) opens the file with named dimensions:
  index dimensions (``row``, ``step``, ...) are netCDF "dimension but not a variable" scales (no
  storage), label dimensions (``state``, ``control``) are string coordinates holding the names;
* an existing output is refused unless the caller asks to overwrite (:func:`refuse_overwrite`: the
  message names the CLI flag or the library argument, whichever the caller uses).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # h5py loads on first use: a generate's parent process never needs it
    import h5py

__all__ = ["add_dimensions", "attach", "file_identity", "refuse_overwrite", "write_array", "write_header"]


def _str_dtype():
    """h5py's variable-length UTF-8 string type."""
    import h5py

    return h5py.string_dtype("utf-8")

_DIM_ONLY = "This is a netCDF dimension but not a netCDF variable. %10d"


def add_dimensions(f: h5py.Group, dims: dict[str, int | Sequence[str]]) -> None:
    """Create dimension scales: an int is an index dimension of that length (no data); a sequence of
    strings is a labelled dimension whose coordinate holds them."""
    for name, v in dims.items():
        if isinstance(v, (int, np.integer)):
            ds = f.create_dataset(name, shape=(int(v),), dtype="f4", track_times=False)
            ds.make_scale(name)
            ds.attrs["NAME"] = np.bytes_(_DIM_ONLY % int(v))
        else:
            ds = f.create_dataset(name, data=np.array([str(s) for s in v], dtype=object), dtype=_str_dtype(),
                                  track_times=False)
            ds.make_scale(name)


def attach(ds: h5py.Dataset, dims: Sequence[str]) -> None:
    f = ds.file
    for i, d in enumerate(dims):
        ds.dims[i].attach_scale(f[d])


def write_array(f: h5py.Group, name: str, data, dims: Sequence[str], units: str | Sequence[str],
                columns: Sequence[str] | None = None, description: str | None = None,
                **kw) -> h5py.Dataset:
    """``f[name] = data`` with its units, column names and dimension scales (created beforehand)."""
    data = np.asarray(data)
    if data.dtype.kind in "US":
        ds = f.create_dataset(name, data=data.astype(object), dtype=_str_dtype(), track_times=False, **kw)
    else:
        ds = f.create_dataset(name, data=data, track_times=False, **kw)
    ds.attrs["units"] = units if isinstance(units, str) else [str(u) for u in units]
    if columns is not None:
        ds.attrs["columns"] = [str(c) for c in columns]
    if description:
        ds.attrs["description"] = description
    attach(ds, dims)
    return ds


def file_identity(path) -> dict:
    """``{"name", "sha256", "bytes"}`` of a file (the source of a derived file)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return {"name": os.path.basename(str(path)), "sha256": h.hexdigest(), "bytes": os.path.getsize(path)}


def write_header(f: h5py.File, fmt: str, version: int, *, params=None, settings: dict | None = None,
                 command: str | None = None, source: dict | None = None) -> None:
    """The file attributes of the convention (``params``: a dataclass or a dict)."""
    import dataclasses

    from .._version import __version__

    f.attrs["format"] = fmt
    f.attrs["format_version"] = int(version)
    f.attrs["package_version"] = __version__
    if params is not None:
        p = params.to_dict() if hasattr(params, "to_dict") else (
            dataclasses.asdict(params)
            if dataclasses.is_dataclass(params) and not isinstance(params, type) else dict(params))
        f.attrs["params"] = json.dumps(p, default=float)
    if settings is not None:
        f.attrs["settings"] = json.dumps(settings, default=str)
    f.attrs["command"] = command if command is not None else " ".join(["moth-ocp", *sys.argv[1:]])
    if source is not None:
        f.attrs["source"] = json.dumps(source)


def refuse_overwrite(path, overwrite: bool, *, how: str = "overwrite=True") -> None:
    """FileExistsError if ``path`` exists and ``overwrite`` is false; ``how`` names the remedy the
    caller can use (``"--overwrite"`` from the CLI, ``"overwrite=True"`` from Python)."""
    if os.path.exists(path) and not overwrite:
        raise FileExistsError(f"output {path} already exists; pass {how} to replace it")
