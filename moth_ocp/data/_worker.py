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

__all__ = ["_job_setup", "_worker_init", "_chunk_rows", "_integrate", "_work", "_work_with_inputs",
           "SUB_CHUNK_ROWS", "_ChunkInFlight"]

# rows per task of the threaded fast path (the kernel's own batch in fast_integrate): every thread
# takes the next such piece of any chunk, so the cores stay busy to the last piece of the job
SUB_CHUNK_ROWS = 4096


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


class _ChunkInFlight:
    """One work chunk of the threaded fast path, integrated as pieces of ``SUB_CHUNK_ROWS`` rows.

    The inputs are sampled (and their digest taken) when the chunk is created; :meth:`submit` hands
    its pieces to ``executor`` (threads of this process: the kernel releases the GIL), each writing
    its rows of ``xf`` / ``status`` in place; :meth:`result` gives what :func:`_work_with_inputs`
    gives, once :meth:`done`.  A piece's rows are the same as in one call for the whole chunk (each
    trajectory is integrated on its own).

    arrays: where the chunk's rows go, (x0 (n, 8), u (n, 3), xf (n, 8) float64, status (n,) int8)
    for its n rows (a slot of the writer's shared memory: then nothing is copied to hand the chunk
    over), or None to allocate them."""

    def __init__(self, index: int, arrays: tuple[np.ndarray, ...] | None = None) -> None:
        ident, cs = _JOB["identity"], _JOB["chunk_size"]
        start, stop = _chunk_rows(index, cs, ident["n_rows"])
        self.index = index
        n = stop - start
        if arrays is None:
            arrays = (np.empty((n, 8)), np.empty((n, 3)), np.empty((n, 8)), np.empty(n, dtype=np.int8))
        x0, u, xf, status = arrays
        self.xf: np.ndarray = xf
        self.status: np.ndarray = status
        if self.xf.shape != (n, 8) or self.status.shape != (n,):
            raise ValueError(f"chunk {index}: buffers for xf {self.xf.shape} and status "
                             f"{self.status.shape}, expected {(n, 8)} and {(n,)}")
        self.x0, self.u = sample_inputs(ident["seed"], _JOB["ranges"], start, stop, out=(x0, u))
        self.digest = _digest(self.x0, self.u)
        self.futures: list = []

    def submit(self, executor) -> list:
        n = len(self.x0)
        self.futures = [executor.submit(self._piece, a, min(n, a + SUB_CHUNK_ROWS))
                        for a in range(0, n, SUB_CHUNK_ROWS)]
        return self.futures

    def _piece(self, a: int, b: int) -> None:
        ident = _JOB["identity"]
        xf, status = _integrate(self.x0[a:b], self.u[a:b], _JOB["params"], ident["method"], ident["rtol"],
                                ident["atol"], 1)
        self.xf[a:b] = xf
        self.status[a:b] = status

    def done(self) -> bool:
        return all(f.done() for f in self.futures)

    def result(self) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        for f in self.futures:
            f.result()  # a piece's exception, raised here
        return self.index, self.xf, self.status, self.digest, self.x0, self.u
