"""HDF5 datasets of sampled trajectories: generation (streaming, resumable, deterministic) and reading.

File layout (``format = "moth_ocp.dataset"``, ``format_version = 1``)::

    /x0      (N, 8) float64   initial states, STATE_NAMES order, CGS units
    /u       (N, 3) float64   controls (F [g cm/s^2], alpha [rad], tau [g cm^2/s^2])
    /xf      (N, 8) float64   states after one wing stroke (params.dt); NaN where FAILED
    /status  (N,)   int8      Status.OK = 0, FALLBACK = 1, FAILED = 2 (FAILED rows are kept)

Every dataset is chunked (``H5_CHUNK_ROWS`` rows), shuffled and gzip-compressed (level 1: about
as small as level 4 on these floats, twice as fast); root attributes hold the format, column
names and units, params and ranges (JSON), seed, n_rows, the integrator method and tolerances
(``atol`` is in units of ``atol_scale`` per state), the sampler, the status counts and the package
version.  No timestamps are
stored anywhere, so the same command gives a byte-identical file.

Sampling (independent of chunking and workers): rows are drawn in fixed blocks of
``SAMPLING_BLOCK`` rows; block ``b`` comes from ``Generator(PCG64(SeedSequence(seed,
spawn_key=(b,))))`` (the ``b``-th child of ``SeedSequence(seed).spawn``) as ``U = random((block,
11))``, and row values are ``low + (high - low) * U`` with columns x0[0..7] then u[0..2] (x0 and y0
draw numbers too, so changing one range never shifts another column).  Row ``i`` of a seed is the
same for every N, chunk size and worker count: a dataset of N rows is the prefix of any larger one.

Generation is split into work chunks of ``chunk_size`` rows.  Each finished chunk is written
atomically (temp file, fsync, ``os.replace``) into a journal directory ``FILE.h5.parts/`` next to
the output, beside a manifest of the job's settings.  Run again after an interruption (Ctrl-C,
SIGKILL, power loss), the job checks the manifest, skips finished chunks, and once all are done
assembles ``FILE.h5.tmp`` slab by slab, fsyncs it, renames it to ``FILE.h5`` and removes the
journal.  The file never exists half-written under its final name.  Peak memory is a few work
chunks, whatever N is.

Inputs outside the sampling box (``--range`` overrides) are integrated all the same: the model is
valid for any finite state and every trajectory carries the integrator's status.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import h5py
import numpy as np

from ._features import INPUT_NAMES, OUTPUT_NAMES, MinMaxScaler, network_inputs, network_outputs
from ._params import CONTROL_NAMES, CONTROL_UNITS, STATE_NAMES, STATE_UNITS, MothParams, SamplingRanges
from ._simulate import REFERENCE_ATOL, REFERENCE_RTOL, Status

__all__ = [
    "FORMAT", "FORMAT_VERSION", "SAMPLING_BLOCK", "H5_CHUNK_ROWS", "DEFAULT_CHUNK_SIZE", "DatasetSpec",
    "GenerateResult", "Dataset", "ValidationReport", "NetworkData", "sample_inputs", "generate_dataset",
    "open_dataset", "validate_dataset", "load_network_data", "save_scalers", "load_scalers",
]

FORMAT = "moth_ocp.dataset"
FORMAT_VERSION = 1
SAMPLING_BLOCK = 4096  # rows per sampling block (part of the data's definition: never change)
SAMPLER = ("SeedSequence(seed, spawn_key=(block,)) -> PCG64 Generator; U = random((4096, 11)); "
           "value = low + (high - low) * U; columns x0[8] then u[3]")
H5_CHUNK_ROWS = 16384  # HDF5 chunk rows (fixed, so the file does not depend on the work chunk size)
DEFAULT_CHUNK_SIZE = 16384  # rows per work chunk (journal granularity)
JOURNAL_SUFFIX = ".parts"
METHODS = ("fast", "reference")


def _default_tolerances(method: str) -> tuple[float, float, list[float]]:
    """(rtol, atol, atol_scale) of a method: the fast method's atol is per unit of its STATE_SCALE."""
    if method == "reference":
        return REFERENCE_RTOL, REFERENCE_ATOL, [1.0] * 8
    try:
        from ._rosenbrock import FAST_ATOL, FAST_RTOL, STATE_SCALE
    except ImportError as e:
        raise ValueError(f"integration method 'fast' is unavailable ({e}); "
                         "use method 'reference'") from None
    return FAST_RTOL, FAST_ATOL, [float(v) for v in STATE_SCALE]

_STATUS_NAMES = {int(s): s.name for s in Status}
_DATASETS = {"x0": 8, "u": 3, "xf": 8}
_READ_SLAB = 65536  # rows per read when streaming a file


# ---------------------------------------------------------------------------------------------
# job description and sampling
# ---------------------------------------------------------------------------------------------
def _int_field(owner: str, name: str, v, lo: int, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise TypeError(f"{owner}.{name} must be an integer, got {v!r}")
    v = int(v)
    if v < lo or (hi is not None and v > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{owner}.{name} must be {rng}, got {v}")
    return v


@dataclass(frozen=True)
class DatasetSpec:
    """What a dataset is: everything that determines its contents.  Validated at construction.

    n: number of rows (>= 1).  seed: 0 <= seed < 2**63.  params/ranges: model and sampling box
    (defaults Table S1/S3).  method: "fast" or "reference".  rtol/atol: integrator tolerances
    (None: the method's defaults).  atol_scale (set at construction, 8 values): the unit of atol
    for each state (fast: its STATE_SCALE; reference: 1, i.e. state units).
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
        object.__setattr__(self, "n", _int_field("DatasetSpec", "n", self.n, 1))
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
        from . import __version__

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
                  stop: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``[start, stop)`` of the seed's sample: (x0 (n, 8), u (n, 3)) float64, CGS units.

    Row i is the same whatever ``start``/``stop`` select it (see the module docstring).
    """
    seed = _int_field("sample_inputs", "seed", seed, 0, 2**63 - 1)
    ranges = SamplingRanges() if ranges is None else ranges
    start = _int_field("sample_inputs", "start", start, 0)
    stop = start + 1 if stop is None else _int_field("sample_inputs", "stop", stop, start)
    if stop == start:
        return np.empty((0, 8)), np.empty((0, 3))
    b0, b1 = start // SAMPLING_BLOCK, (stop - 1) // SAMPLING_BLOCK
    blocks = [np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(b,))))
              .random((SAMPLING_BLOCK, 11)) for b in range(b0, b1 + 1)]
    U = np.concatenate(blocks)[start - b0 * SAMPLING_BLOCK: stop - b0 * SAMPLING_BLOCK]
    lo, hi = _bounds(ranges)
    V = lo + (hi - lo) * U
    return np.ascontiguousarray(V[:, :8]), np.ascontiguousarray(V[:, 8:])


def _digest(x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    h = hashlib.sha256(np.ascontiguousarray(x0).tobytes())
    h.update(np.ascontiguousarray(u).tobytes())
    return np.frombuffer(h.digest(), dtype=np.uint8).copy()


# ---------------------------------------------------------------------------------------------
# integration of one work chunk (in the parent or in a spawned worker process)
# ---------------------------------------------------------------------------------------------
_JOB: dict = {}


def _job_setup(identity: dict, chunk_size: int, threads: int) -> None:
    _JOB.clear()
    _JOB.update(identity=identity, chunk_size=chunk_size, threads=threads,
                params=MothParams.from_dict(identity["params"]),
                ranges=SamplingRanges.from_dict(identity["ranges"]))


def _watch_parent(parent_pid: int) -> None:
    """Exit as soon as the parent is gone (SIGKILL leaves the pool's workers blocked forever)."""
    while os.getppid() == parent_pid:
        time.sleep(0.5)
    os._exit(3)


def _worker_init(identity: dict, chunk_size: int, threads: int, parent_pid: int) -> None:
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the pool
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="watch-parent").start()
    _job_setup(identity, chunk_size, threads)


def _chunk_rows(index: int, chunk_size: int, n: int) -> tuple[int, int]:
    start = index * chunk_size
    return start, min(n, start + chunk_size)


def _integrate(x0: np.ndarray, u: np.ndarray, params: MothParams, method: str, rtol: float, atol: float,
               threads: int) -> tuple[np.ndarray, np.ndarray]:
    from ._simulate import simulate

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


# ---------------------------------------------------------------------------------------------
# the journal
# ---------------------------------------------------------------------------------------------
def _fsync_dir(path: str) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _atomic_write(path: str, write: Callable) -> None:
    tmp = path + ".tmp"
    with open(tmp, "wb") as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    _fsync_dir(os.path.dirname(path) or ".")


def _manifest_hash(manifest: dict) -> np.ndarray:
    blob = json.dumps(manifest, sort_keys=True).encode()
    return np.frombuffer(hashlib.sha256(blob).digest(), dtype=np.uint8).copy()


def _part_path(journal: str, index: int) -> str:
    return os.path.join(journal, f"part-{index:08d}.npz")


def _write_part(journal: str, index: int, rows: tuple[int, int], xf, status, digest, mhash) -> None:
    def write(fh):
        np.savez(fh, rows=np.array(rows, dtype=np.int64), xf=xf, status=status, digest=digest,
                 manifest=mhash)

    _atomic_write(_part_path(journal, index), write)


def _read_part(journal: str, index: int, rows: tuple[int, int], mhash: np.ndarray) -> dict:
    """Load and check one journal part; ValueError naming the file if it is not the expected part."""
    p = _part_path(journal, index)
    try:
        with np.load(p, allow_pickle=False) as z:
            d = {k: z[k] for k in ("rows", "xf", "status", "digest", "manifest")}
    except (OSError, ValueError, KeyError, EOFError) as e:
        raise ValueError(f"journal part {p} is unreadable ({e})") from None
    n = rows[1] - rows[0]
    if (d["rows"].tolist() != list(rows) or not np.array_equal(d["manifest"], mhash)
            or d["xf"].shape != (n, 8) or d["xf"].dtype != np.float64 or d["status"].shape != (n,)
            or d["status"].dtype != np.int8 or d["digest"].shape != (32,)):
        raise ValueError(f"journal part {p} does not belong to this job (rows {d['rows'].tolist()}, "
                         f"expected {list(rows)})")
    return d


class _Lock:
    """An exclusive, non-blocking flock on the journal directory (released by the OS on SIGKILL)."""

    def __init__(self, journal: str):
        self.fd = os.open(journal, os.O_RDONLY)
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX
            return
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self.fd)
            raise OSError(f"another 'moth-ocp generate' is writing {journal} right now") from None

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def _diff(a: dict, b: dict) -> list[str]:
    keys = sorted(set(a) | set(b))
    return [f"{k}: journal {a.get(k)!r} vs now {b.get(k)!r}" for k in keys if a.get(k) != b.get(k)]


# ---------------------------------------------------------------------------------------------
# generation
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GenerateResult:
    """Outcome of :func:`generate_dataset`: counts per Status name, chunks reused and computed."""

    path: str
    n_rows: int
    counts: dict
    chunks_total: int
    chunks_resumed: int
    chunks_computed: int
    elapsed_s: float
    already_complete: bool = False


def generate_dataset(path, spec: DatasetSpec, *, chunk_size: int = DEFAULT_CHUNK_SIZE, workers: int = 1,
                     threads: int = 1, overwrite: bool = False, progress: bool = False,
                     log: Callable[[str], None] | None = None, scheduler=None) -> GenerateResult:
    """Sample, integrate and write (or resume writing) the dataset ``spec`` to ``path`` (HDF5).

    chunk_size: rows per work chunk (journal granularity; does not change the file).
    workers: processes integrating chunks (1: in this process); threads: threads per worker.
    scheduler: a Dask scheduler address (``tcp://HOST:8786``) or Client: chunks run on that cluster
    instead (``workers`` is then unused; see ``_dask``); the file is the same.
    overwrite: replace an existing output and discard a journal of a different job.
    progress: show a tqdm bar on stderr.  log: callable for one-line messages.

    Raises FileNotFoundError (missing directory), FileExistsError (complete output without
    overwrite), ValueError/TypeError (bad arguments, a journal of a different job).
    """
    t_start = time.perf_counter()
    log = log or (lambda msg: None)
    if not isinstance(spec, DatasetSpec):
        raise TypeError(f"generate_dataset: spec must be a DatasetSpec, got {type(spec).__name__}")
    chunk_size = _int_field("generate_dataset", "chunk_size", chunk_size, 1)
    workers = _int_field("generate_dataset", "workers", workers, 1)
    threads = _int_field("generate_dataset", "threads", threads, 1)
    path = os.path.abspath(os.fspath(path))
    directory = os.path.dirname(path)
    if not os.path.isdir(directory):
        raise FileNotFoundError(f"output directory {directory} does not exist (output {path})")
    if os.path.isdir(path):
        raise ValueError(f"output {path} is a directory")
    identity = spec.identity()
    manifest = dict(identity, chunk_size=chunk_size)
    mhash = _manifest_hash(manifest)
    journal = path + JOURNAL_SUFFIX
    nchunks = -(-spec.n // chunk_size)

    if os.path.exists(path):
        if os.path.isdir(journal) and _output_matches(path, identity):
            # killed between the final rename and the journal's removal: finish the cleanup
            shutil.rmtree(journal, ignore_errors=True)
            with open_dataset(path) as ds:
                counts = ds.status_counts()
            return GenerateResult(path, spec.n, counts, nchunks, nchunks, 0,
                                  time.perf_counter() - t_start, already_complete=True)
        if not overwrite:
            raise FileExistsError(f"output {path} already exists; pass --overwrite (overwrite=True) "
                                  "to replace it")

    if os.path.exists(journal) and not os.path.isdir(journal):
        raise ValueError(f"journal path {journal} exists and is not a directory")
    os.makedirs(journal, exist_ok=True)
    lock = _Lock(journal)
    try:
        mpath = os.path.join(journal, "manifest.json")
        parts = sorted(f for f in os.listdir(journal) if f.startswith("part-") and f.endswith(".npz"))
        if os.path.exists(mpath):
            try:
                with open(mpath) as fh:
                    old = json.load(fh)
            except (OSError, json.JSONDecodeError) as e:
                raise ValueError(f"journal manifest {mpath} is unreadable ({e}); remove {journal}") from None
            if old != manifest:
                diffs = _diff(old, manifest)
                if not overwrite:
                    hint = ("; rerun with the original --chunk-size" if [d for d in diffs if
                                                                         d.startswith("chunk_size")]
                            and len(diffs) == 1 else "")
                    raise ValueError(f"{journal} holds an unfinished job with other settings ("
                                     + "; ".join(diffs) + f"){hint}; rerun with the original settings, "
                                     "or pass --overwrite to discard it")
                log(f"discarding the unfinished job in {journal} (settings differ)")
                for f in os.listdir(journal):
                    os.remove(os.path.join(journal, f))
                parts = []
                old = None
        else:
            old = None
            if parts:
                raise ValueError(f"journal {journal} has parts but no manifest; remove it to start over")
        if old is None:
            _atomic_write(mpath, lambda fh: fh.write(json.dumps(manifest, indent=1).encode()))
        for f in os.listdir(journal):
            if f.endswith(".tmp"):
                os.remove(os.path.join(journal, f))

        done: set[int] = set()
        for f in parts:
            try:
                idx = int(f[5:13])
            except ValueError:
                continue
            if idx >= nchunks:
                continue
            try:
                _read_part(journal, idx, _chunk_rows(idx, chunk_size, spec.n), mhash)
            except ValueError as e:
                log(f"recomputing: {e}")
                os.remove(os.path.join(journal, f))
                continue
            done.add(idx)
        todo = [i for i in range(nchunks) if i not in done]
        if done:
            log(f"resuming {path}: {len(done)} of {nchunks} chunks already done")

        bar = None
        if progress and todo:
            from tqdm import tqdm

            done_rows = sum(b - a for a, b in (_chunk_rows(i, chunk_size, spec.n) for i in done))
            bar = tqdm(total=spec.n, initial=int(done_rows), unit="traj", unit_scale=True, file=sys.stderr,
                       desc="integrating", dynamic_ncols=True)
        try:
            _run_chunks(todo, identity, chunk_size, workers, threads, journal, mhash, spec.n, bar,
                        scheduler)
        finally:
            if bar is not None:
                bar.close()
        counts = _assemble(path, journal, spec, identity, chunk_size, nchunks, mhash, progress)
        shutil.rmtree(journal, ignore_errors=True)
    finally:
        lock.release()
    return GenerateResult(path, spec.n, counts, nchunks, len(done), len(todo), time.perf_counter() - t_start)


def _run_chunks(todo, identity, chunk_size, workers, threads, journal, mhash, n, bar,
                scheduler=None) -> None:
    def store(res):
        index, xf, status, digest = res
        rows = _chunk_rows(index, chunk_size, n)
        _write_part(journal, index, rows, xf, status, digest, mhash)
        if bar is not None:
            bar.update(rows[1] - rows[0])

    if not todo:
        return
    if scheduler is not None:  # a Dask cluster computes the chunks; they are stored here as below
        from ._dask import run_chunks_dask

        run_chunks_dask(scheduler, todo, identity, chunk_size, threads, store)
        return
    if workers == 1 or len(todo) == 1:
        _job_setup(identity, chunk_size, threads)
        for i in todo:
            store(_work(i))
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ex = ProcessPoolExecutor(min(workers, len(todo)), mp_context=mp.get_context("spawn"),
                             initializer=_worker_init, initargs=(identity, chunk_size, threads, os.getpid()))
    clean = False
    try:
        pending, queue = set(), list(reversed(todo))
        while queue or pending:
            while queue and len(pending) < 2 * workers:  # bounded: memory stays a few chunks
                pending.add(ex.submit(_work, queue.pop()))
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                store(fut.result())
        clean = True
    except BrokenProcessPool:
        raise ChildProcessError("a worker process died (killed, or out of memory?); the finished chunks "
                                "are kept: run the same command again to resume") from None
    finally:
        if not clean:  # interrupted or failed: stop the workers now, not after their current chunk
            for p in list((getattr(ex, "_processes", None) or {}).values()):
                p.terminate()
        ex.shutdown(wait=clean, cancel_futures=True)


def _root_attrs(spec: DatasetSpec, identity: dict) -> dict:
    return {
        "format": FORMAT, "format_version": FORMAT_VERSION, "package_version": identity["package_version"],
        "n_rows": spec.n, "seed": spec.seed, "params": json.dumps(identity["params"]),
        "ranges": json.dumps(identity["ranges"]), "method": spec.method, "rtol": spec.rtol,
        "atol": spec.atol, "atol_scale": list(spec.atol_scale), "horizon_s": spec.params.dt,
        "sampler": SAMPLER, "sampling_block": SAMPLING_BLOCK,
        "state_names": list(STATE_NAMES), "state_units": list(STATE_UNITS),
        "control_names": list(CONTROL_NAMES), "control_units": list(CONTROL_UNITS),
        "status_codes": json.dumps({v: k for k, v in _STATUS_NAMES.items()}),
    }


def _assemble(path, journal, spec, identity, chunk_size, nchunks, mhash, progress) -> dict:
    """Stream the journal into ``path + '.tmp'`` in whole HDF5 chunks, fsync, rename.  Returns counts."""
    tmp = path + ".tmp"
    n = spec.n
    H = min(n, H5_CHUNK_ROWS)
    counts = np.zeros(3, dtype=np.int64)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, unit="row", unit_scale=True, file=sys.stderr, desc="writing", dynamic_ncols=True)
    try:
        with h5py.File(tmp, "w") as f:
            kw = dict(compression="gzip", compression_opts=1, shuffle=True, track_times=False)
            dsets = {k: f.create_dataset(k, shape=(n, c), dtype=np.float64, chunks=(H, c), **kw)
                     for k, c in _DATASETS.items()}
            dsets["status"] = f.create_dataset("status", shape=(n,), dtype=np.int8, chunks=(H,), **kw)
            for k, (names, units) in {"x0": (STATE_NAMES, STATE_UNITS), "xf": (STATE_NAMES, STATE_UNITS),
                                      "u": (CONTROL_NAMES, CONTROL_UNITS)}.items():
                dsets[k].attrs["columns"] = list(names)
                dsets[k].attrs["units"] = list(units)
            dsets["status"].attrs["codes"] = json.dumps({v: k for k, v in _STATUS_NAMES.items()})
            buf: dict[str, list] = {k: [] for k in dsets}
            written = 0
            buffered = 0

            def flush(upto_all: bool):
                nonlocal written, buffered
                while buffered >= H or (upto_all and buffered > 0):
                    m = min(H, buffered)
                    for k in dsets:
                        a = np.concatenate(buf[k])
                        dsets[k][written:written + m] = a[:m]
                        buf[k] = [a[m:]]
                    written += m
                    buffered -= m
                    if bar is not None:
                        bar.update(m)

            for i in range(nchunks):
                rows = _chunk_rows(i, chunk_size, n)
                d = _read_part(journal, i, rows, mhash)
                x0, u = sample_inputs(spec.seed, spec.ranges, *rows)
                if not np.array_equal(_digest(x0, u), d["digest"]):
                    raise ValueError(f"journal part {_part_path(journal, i)}: its inputs differ from the "
                                     "seed's sample (was the journal written by another numpy?)")
                st = d["status"]
                bad_status = ~np.isin(st, list(_STATUS_NAMES))
                if bad_status.any():
                    r = int(np.flatnonzero(bad_status)[0])
                    raise ValueError(f"row {rows[0] + r}: invalid status {int(st[r])}")
                cert = st != Status.FAILED
                nonfinite = ~np.isfinite(d["xf"]) & cert[:, None]
                if nonfinite.any():
                    r, c = np.argwhere(nonfinite)[0]
                    raise ValueError(f"row {rows[0] + r}, column {c} ({STATE_NAMES[c]}): the integrator "
                                     "returned a non-finite certified final state")
                counts += np.bincount(st, minlength=3)[:3]
                for k, a in (("x0", x0), ("u", u), ("xf", d["xf"]), ("status", st)):
                    buf[k].append(a)
                buffered += rows[1] - rows[0]
                flush(False)
            flush(True)
            assert written == n
            attrs = _root_attrs(spec, identity)
            attrs["status_counts"] = json.dumps({_STATUS_NAMES[c]: int(counts[c]) for c in range(3)})
            for k, v in attrs.items():
                f.attrs[k] = v
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        _fsync_dir(os.path.dirname(path))
    finally:
        if bar is not None:
            bar.close()
    return {_STATUS_NAMES[c]: int(counts[c]) for c in range(3)}


def _output_matches(path: str, identity: dict) -> bool:
    try:
        with open_dataset(path) as ds:
            return ds.identity() == identity
    except (OSError, ValueError, TypeError):
        return False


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
            counts += np.bincount(np.clip(st, 0, 2).astype(np.int64), minlength=3)[:3]
        return {_STATUS_NAMES[c]: int(counts[c]) for c in range(3)}

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> Dataset:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Dataset({self.path!r}, n_rows={self.n_rows}, seed={self.seed}, method={self.method!r})"


def open_dataset(path) -> Dataset:
    """Open and check (format, attributes, dataset names, shapes, dtypes) a dataset file; lazy arrays.

    Raises FileNotFoundError, or ValueError naming what is wrong for an unreadable or foreign file.
    Contents (finiteness, status values) are checked by :func:`validate_dataset`.
    """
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


def validate_dataset(path, *, check_rows: int = 0, check_seed: int = 0, tol: float = 1e-6,
                     check_inputs: bool = True, workers: int | None = None) -> ValidationReport:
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
            counts += np.bincount(np.clip(st, 0, 2).astype(np.int64), minlength=3)[:3]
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
                from ._simulate import simulate

                r = simulate(x0, u, params=ds.params, method="reference", workers=workers)
                okr = r.status != Status.FAILED
                if not okr.all():
                    problem(f"the reference could not certify {int((~okr).sum())} of the re-checked rows "
                            f"(first: row {int(pick[~okr][0])})")
                if okr.any():
                    ref, got = r.xf[okr], xf[okr]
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
            return tuple(_take_rows(d, idx) for d in (ds.x0, ds.u, ds.xf))

    def save_scalers(self, path) -> None:
        save_scalers(path, self.x_scaler, self.y_scaler)


def save_scalers(path, x_scaler: MinMaxScaler, y_scaler: MinMaxScaler) -> None:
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
    _atomic_write(path, lambda fh: fh.write(json.dumps(doc, indent=1).encode()))


def load_scalers(path) -> tuple[MinMaxScaler, MinMaxScaler]:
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


def load_network_data(path, *, test_fraction: float = 0.1, val_fraction: float = 0.2,
                      max_rows: int | None = None, dtype=np.float32) -> NetworkData:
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
