"""What a dataset is: the file format constants, :class:`DatasetSpec` and the seeded sampling.

Sampling (independent of chunking and workers): rows are drawn in fixed blocks of
``SAMPLING_BLOCK`` rows; block ``b`` comes from ``Generator(PCG64(SeedSequence(seed,
spawn_key=(b,))))`` (the ``b``-th child of ``SeedSequence(seed).spawn``) as ``U = random((block,
11))``, and row values are ``low + (high - low) * U`` with columns x0[0..7] then u[0..2] (x0 and y0
draw numbers too, so changing one range never shifts another column).  Row ``i`` of a seed is the
same for every N, chunk size and worker count: a dataset of N rows is the prefix of any larger one.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field

import numpy as np

from .._util import int_field
from .._version import __version__
from ..integrate import (
    FAST_ATOL,
    FAST_RTOL,
    REFERENCE_ATOL,
    REFERENCE_RTOL,
    STATUS_NAMES,
    TOLERANCE_SCALE,
)
from ..model import MothParams, SamplingRanges

__all__ = ["FORMAT", "FORMAT_VERSION", "SAMPLING_BLOCK", "SAMPLER", "H5_CHUNK_ROWS", "DEFAULT_CHUNK_SIZE",
           "JOURNAL_SUFFIX", "METHODS", "MAX_ROWS", "DatasetSpec", "sample_inputs"]


FORMAT = "moth_ocp.dataset"
FORMAT_VERSION = 1
SAMPLING_BLOCK = 4096  # rows per sampling block (part of the data's definition: never change)
SAMPLER = ("SeedSequence(seed, spawn_key=(block,)) -> PCG64 Generator; U = random((4096, 11)); "
           "value = low + (high - low) * U; columns x0[8] then u[3]")
H5_CHUNK_ROWS = 16384  # HDF5 chunk rows (fixed, so the file does not depend on the work chunk size)
DEFAULT_CHUNK_SIZE = 16384  # rows per work chunk (journal granularity)
JOURNAL_SUFFIX = ".parts"
MAX_ROWS = 10**10  # largest n of a DatasetSpec (about 1.5 TB of output): refused before any work
JOURNAL_BYTES_PER_ROW = 70  # journal part bytes per row (xf, status), for the free-space check
FILE_BYTES_PER_ROW = 160  # final file bytes per row, uncompressed upper bound (x0, u, xf, status)
METHODS = ("fast", "reference")


def _default_tolerances(method: str) -> tuple[float, float, list[float]]:
    """(rtol, atol, atol_scale) of a method: the fast method's atol is per unit of its TOLERANCE_SCALE."""
    if method == "reference":
        return REFERENCE_RTOL, REFERENCE_ATOL, [1.0] * 8
    return FAST_RTOL, FAST_ATOL, [float(v) for v in TOLERANCE_SCALE]

_STATUS_NAMES = STATUS_NAMES
_DATASETS = {"x0": 8, "u": 3, "xf": 8}
_READ_SLAB = 65536  # rows per read when streaming a file



# ---------------------------------------------------------------------------------------------
# job description and sampling
# ---------------------------------------------------------------------------------------------
_int_field = int_field


@dataclass(frozen=True)
class DatasetSpec:
    """What a dataset is: everything that determines its contents.  Validated at construction.

    n: number of rows (>= 1).  seed: 0 <= seed < 2**63.  params/ranges: model and sampling box
    (defaults Table S1/S3).  method: "fast" or "reference".  rtol/atol: integrator tolerances
    (None: the method's defaults).  atol_scale (set at construction, 8 values): the unit of atol
    for each state (fast: its TOLERANCE_SCALE; reference: 1, i.e. state units).
    """

    n: int
    seed: int = 0
    params: MothParams = field(default_factory=MothParams)
    ranges: SamplingRanges = field(default_factory=SamplingRanges)
    method: str = "fast"
    rtol: float | None = None
    atol: float | None = None
    atol_scale: tuple = field(default=(), init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "n", _int_field("DatasetSpec", "n", self.n, 1, MAX_ROWS))
        object.__setattr__(self, "seed", _int_field("DatasetSpec", "seed", self.seed, 0, 2**63 - 1))
        if not isinstance(self.params, MothParams):
            raise TypeError(f"DatasetSpec.params must be a MothParams, got {type(self.params).__name__}")
        if not isinstance(self.ranges, SamplingRanges):
            raise TypeError(f"DatasetSpec.ranges must be a SamplingRanges, got {type(self.ranges).__name__}")
        if self.method not in METHODS:
            raise ValueError(f"DatasetSpec.method must be one of {METHODS}, got {self.method!r}")
        *defaults, self_scale = _default_tolerances(self.method)
        object.__setattr__(self, "atol_scale", tuple(self_scale))
        for name, default in zip(("rtol", "atol"), defaults, strict=True):
            v = getattr(self, name)
            v = default if v is None else v
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise TypeError(f"DatasetSpec.{name} must be a number, got {v!r}") from None
            if not (math.isfinite(v) and 0 < v < 1):
                raise ValueError(f"DatasetSpec.{name} must be in (0, 1), got {v!r}")
            object.__setattr__(self, name, v)

    def identity(self) -> dict:
        """JSON-able description of the contents (what a resumed job must match)."""
        return {"format": FORMAT, "format_version": FORMAT_VERSION, "package_version": __version__,
                "n_rows": self.n, "seed": self.seed, "params": self.params.to_dict(),
                "ranges": self.ranges.to_dict(), "method": self.method, "rtol": self.rtol,
                "atol": self.atol, "atol_scale": list(self.atol_scale), "sampler": SAMPLER,
                "sampling_block": SAMPLING_BLOCK,
                "horizon_s": self.params.dt}


def _bounds(ranges: SamplingRanges) -> tuple[np.ndarray, np.ndarray]:
    (sl, sh), (cl, ch) = ranges.state_bounds(), ranges.control_bounds()
    return np.array(sl + cl, dtype=np.float64), np.array(sh + ch, dtype=np.float64)


def sample_inputs(seed: int, ranges: SamplingRanges | None = None, start: int = 0,
                  stop: int | None = None, *, out: tuple[np.ndarray, np.ndarray] | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``[start, stop)`` of the seed's sample: (x0 (n, 8), u (n, 3)) float64, CGS units.

    Row i is the same whatever ``start``/``stop`` select it (see the module docstring).
    out: two C-contiguous float64 arrays of shapes (n, 8) and (n, 3) to write the rows into (for
    example shared memory); they are returned.
    """
    seed = _int_field("sample_inputs", "seed", seed, 0, 2**63 - 1)
    ranges = SamplingRanges() if ranges is None else ranges
    start = _int_field("sample_inputs", "start", start, 0)
    stop = start + 1 if stop is None else _int_field("sample_inputs", "stop", stop, start)
    if out is not None:
        for name, a, shape in zip(("x0", "u"), out, ((stop - start, 8), (stop - start, 3)), strict=True):
            if not (isinstance(a, np.ndarray) and a.shape == shape and a.dtype == np.float64
                    and a.flags.c_contiguous and a.flags.writeable):
                got = f"{a.dtype} {a.shape}" if isinstance(a, np.ndarray) else type(a).__name__
                raise ValueError(f"sample_inputs: out {name} must be a writable C-contiguous float64 "
                                 f"array of shape {shape}, got {got}")
    if stop == start:
        return (np.empty((0, 8)), np.empty((0, 3))) if out is None else out
    lo, hi = _bounds(ranges)
    V = np.empty((stop - start, 11))  # (n, 11): x0 columns then u columns
    for b in range(start // SAMPLING_BLOCK, (stop - 1) // SAMPLING_BLOCK + 1):
        g = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(b,))))
        r0, r1 = max(start, b * SAMPLING_BLOCK), min(stop, (b + 1) * SAMPLING_BLOCK)  # rows of block b
        if r1 - r0 == SAMPLING_BLOCK:  # the whole block: drawn in place
            g.random(out=V[r0 - start: r1 - start])
        else:  # the block's numbers are drawn in full (row i never depends on start/stop)
            o = b * SAMPLING_BLOCK
            V[r0 - start: r1 - start] = g.random((SAMPLING_BLOCK, 11))[r0 - o: r1 - o]
    # low + (high - low) * U (the product rounded, then the sum: the same numbers as the
    # expression), straight into the two contiguous outputs
    d = hi - lo
    x0 = np.multiply(V[:, :8], d[:8], out=None if out is None else out[0])
    x0 += lo[:8]
    u = np.multiply(V[:, 8:], d[8:], out=None if out is None else out[1])
    u += lo[8:]
    return x0, u


def _digest(x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    h = hashlib.sha256(np.ascontiguousarray(x0).data)  # the arrays' bytes, without a copy
    h.update(np.ascontiguousarray(u).data)
    return np.frombuffer(h.digest(), dtype=np.uint8).copy()
