"""The work of one chunk of a dataset job: sample its rows, integrate them (in this process,
a spawned pool worker or a Dask worker).
"""

from __future__ import annotations

import numpy as np

from .._util import watch_parent
from ..integrate import Status, simulate
from ..model import MothParams, SamplingRanges
from ._spec import (
    _digest,
    sample_inputs,
)

__all__ = ["_job_setup", "_worker_init", "_chunk_rows", "_integrate", "_work", "_work_with_inputs"]


# ---------------------------------------------------------------------------------------------
# integration of one work chunk (in the parent or in a spawned worker process)
# ---------------------------------------------------------------------------------------------
_JOB: dict = {}


def _job_setup(identity: dict, chunk_size: int, threads: int) -> None:
    _JOB.clear()
    _JOB.update(identity=identity, chunk_size=chunk_size, threads=threads,
                params=MothParams.from_dict(identity["params"]),
                ranges=SamplingRanges.from_dict(identity["ranges"]))


def _worker_init(identity: dict, chunk_size: int, threads: int, parent_pid: int) -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the pool
    # exit as soon as the parent is gone (SIGKILL leaves the pool's workers blocked forever)
    watch_parent(parent_pid, exit_code=3, interval=0.5)
    _job_setup(identity, chunk_size, threads)


def _chunk_rows(index: int, chunk_size: int, n: int) -> tuple[int, int]:
    start = index * chunk_size
    return start, min(n, start + chunk_size)


def _integrate(x0: np.ndarray, u: np.ndarray, params: MothParams, method: str, rtol: float, atol: float,
               threads: int) -> tuple[np.ndarray, np.ndarray]:
    r = simulate(x0, u, params=params, method=method, rtol=rtol, atol=atol, workers=threads)
    xf = np.ascontiguousarray(r.xf, dtype=np.float64)
    status = np.ascontiguousarray(r.status, dtype=np.int8)
    if xf.shape != x0.shape or status.shape != (len(x0),):
        raise RuntimeError(f"simulate returned xf {xf.shape}, status {status.shape} for {len(x0)} rows")
    xf[status == Status.FAILED] = np.nan
    return xf, status


def _work(index: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    ident, cs = _JOB["identity"], _JOB["chunk_size"]
    start, stop = _chunk_rows(index, cs, ident["n_rows"])
    x0, u = sample_inputs(ident["seed"], _JOB["ranges"], start, stop)
    xf, status = _integrate(x0, u, _JOB["params"], ident["method"], ident["rtol"], ident["atol"],
                            _JOB["threads"])
    return index, xf, status, _digest(x0, u)


def _work_with_inputs(index: int, threads: int | None = None
                      ) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_work` plus the chunk's sampled inputs (x0 (n, 8), u (n, 3)), so that the writer
    need not sample them a second time.  threads: integrator threads for this chunk (default: the
    job's; the rows do not depend on it)."""
    ident, cs = _JOB["identity"], _JOB["chunk_size"]
    start, stop = _chunk_rows(index, cs, ident["n_rows"])
    x0, u = sample_inputs(ident["seed"], _JOB["ranges"], start, stop)
    xf, status = _integrate(x0, u, _JOB["params"], ident["method"], ident["rtol"], ident["atol"],
                            _JOB["threads"] if threads is None else threads)
    return index, xf, status, _digest(x0, u), x0, u
