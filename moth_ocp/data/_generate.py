"""Dataset generation (streaming, resumable, deterministic) into the HDF5 format described here.

HDF5 datasets of sampled trajectories: generation (streaming, resumable, deterministic) and reading.

File layout (``format = "moth_ocp.dataset"``, ``format_version = 1``)::

    /x0      (N, 8) float64   initial states, STATE_NAMES order, CGS units
    /u       (N, 3) float64   controls (F [g cm/s^2], alpha [rad], tau [g cm^2/s^2])
    /xf      (N, 8) float64   states after one wing stroke (params.dt); NaN where FAILED
    /status  (N,)   int8      Status.OK = 0, FALLBACK = 1, FAILED = 2 (FAILED rows are kept)

Every dataset is chunked (``H5_CHUNK_ROWS`` rows); ``status`` is shuffled and gzip-compressed, the
float datasets are not compressed (shuffle + gzip level 1 saved only 10-20 % on these random
numbers and cost more CPU than a tenth of the integration, issue 12); root attributes hold the format, column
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

Generation is split into work chunks of ``chunk_size`` rows, integrated by ``workers x threads``
threads (fast method; each takes the next 4096-row piece of any chunk) or by ``workers`` spawned
processes (reference method).  Each finished chunk is written
atomically (temp file, fsync, ``os.replace``) into a journal directory ``FILE.h5.parts/`` next to
the output, beside a manifest of the job's settings, and handed to a writer process that fills a
fresh temp file ``.FILE.h5.XXXXXXXX.tmp`` (mkstemp: never a planted symlink) in row order while
the other chunks are integrated.  When all are done the temp file is fsynced, renamed to
``FILE.h5`` and the journal removed.  Run again after an interruption (Ctrl-C, SIGKILL, power
loss), the job checks the manifest, skips finished chunks (the writer reads them from the
journal) and computes the rest.  The file never exists half-written under its final name.  Peak
memory is a few work chunks, whatever N is.

Inputs outside the sampling box (``--range`` overrides) are integrated all the same: the model is
valid for any finite state and every trajectory carries the integrator's status.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .._util import (
    atomic_write,
    check_free_space,
    check_owned,
    commit_file,
    committed_temp,
    disk_full_message,
    make_temp,
    progress_bar,
    remove_quietly,
    spawn_context,
)
from ..integrate import Status
from ..model import CONTROL_NAMES, CONTROL_UNITS, STATE_NAMES, STATE_UNITS
from ._convention import add_dimensions, attach
from ._hdf5 import open_dataset
from ._journal import _diff, _Lock, _manifest_hash, _part_index, _part_path, _read_part, _write_part
from ._ring import RING_SLOTS, ChunkRing, ring_fits
from ._spec import (
    _DATASETS,
    _STATUS_NAMES,
    DEFAULT_CHUNK_SIZE,
    FILE_BYTES_PER_ROW,
    FORMAT,
    FORMAT_VERSION,
    H5_CHUNK_ROWS,
    JOURNAL_BYTES_PER_ROW,
    JOURNAL_SUFFIX,
    SAMPLER,
    SAMPLING_BLOCK,
    DatasetSpec,
    _digest,
    _int_field,
    sample_inputs,
)
from ._worker import (
    SUB_CHUNK_ROWS,
    _chunk_rows,
    _ChunkInFlight,
    _job_setup,
    _work,
    _work_with_inputs,
    _worker_init,
)

__all__ = ["GenerateResult", "generate_dataset"]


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


def generate_dataset(path: str | os.PathLike[str], spec: DatasetSpec, *,
                     chunk_size: int = DEFAULT_CHUNK_SIZE, workers: int = 1, threads: int = 1,
                     overwrite: bool = False, progress: bool = False,
                     log: Callable[[str], None] | None = None, scheduler=None,
                     remedy: str = "overwrite=True") -> GenerateResult:
    """Sample, integrate and write (or resume writing) the dataset ``spec`` to ``path`` (HDF5).

    chunk_size: rows per work chunk (journal granularity; does not change the file).
    workers: chunks integrated at once: for the fast method ``workers x threads`` threads of this
    process, which take the chunks' 4096-row pieces in turn; for the reference method spawned
    processes (1: one chunk at a time, in this process, with all the threads); threads:
    integrator threads per worker.
    scheduler: a Dask scheduler address (``tcp://HOST:8786``) or Client: chunks run on that cluster
    instead (``workers`` is then unused; see ``_dask``); the file is the same.
    overwrite: replace an existing output and discard a journal of a different job.
    remedy: how the caller spells "overwrite" in the error messages (the CLI: "--overwrite").
    progress: show progress on stderr (a tqdm bar on a terminal, periodic lines otherwise).
    log: callable for one-line messages.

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
            raise FileExistsError(f"output {path} already exists; pass {remedy} to replace it")

    if os.path.lexists(journal) and (os.path.islink(journal) or not os.path.isdir(journal)):
        raise ValueError(f"journal path {journal} exists and is not a directory")
    check_owned(journal, "journal directory")  # another user's journal is never trusted
    os.makedirs(journal, mode=0o755, exist_ok=True)
    check_owned(journal, "journal directory")
    lock = _Lock(journal)
    try:
        mpath = os.path.join(journal, "manifest.json")
        parts = sorted(f for f in os.listdir(journal) if _part_index(f) is not None)
        if os.path.exists(mpath):
            try:
                with open(mpath) as fh:
                    old = json.load(fh)
            except (OSError, json.JSONDecodeError) as e:
                raise ValueError(f"journal manifest {mpath} is unreadable ({e}); remove {journal}") from None
            if old != manifest and not parts:  # nothing computed under the old settings: start afresh
                log(f"replacing the empty journal {journal} (it holds no finished chunk)")
                old = None
            elif old != manifest:
                diffs = _diff(old, manifest)
                if not overwrite:
                    hint = ("; rerun with the original --chunk-size" if [d for d in diffs if
                                                                         d.startswith("chunk_size")]
                            and len(diffs) == 1 else "")
                    raise ValueError(f"{journal} holds an unfinished job with other settings ("
                                     + "; ".join(diffs) + f"){hint}; rerun with the original settings, "
                                     f"or pass {remedy} to discard it")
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
            atomic_write(mpath, lambda fh: fh.write(json.dumps(manifest, indent=1).encode()))
        for f in os.listdir(journal):
            if f.endswith(".tmp"):
                os.remove(os.path.join(journal, f))
        _remove_stale_temps(path)

        done: set[int] = set()
        for f in parts:
            idx = _part_index(f)
            if idx is None or idx >= nchunks:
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
        rows_todo = sum(b - a for a, b in (_chunk_rows(i, chunk_size, spec.n) for i in todo))
        check_free_space(journal, rows_todo * JOURNAL_BYTES_PER_ROW + 2**20, f"the journal of {path}")

        bar = None
        if progress and todo:
            done_rows = sum(b - a for a, b in (_chunk_rows(i, chunk_size, spec.n) for i in done))
            bar = progress_bar(spec.n, "integrating", "traj", initial=int(done_rows))
        if scheduler is None and todo:
            # local run: the final file is written while the chunks are integrated (a writer
            # process takes the chunks in row order); the journal is written as before
            check_free_space(os.path.dirname(path), spec.n * FILE_BYTES_PER_ROW + 2**20,
                             f"the final file {path}")
            try:
                counts = _stream(path, journal, spec, identity, chunk_size, nchunks, mhash, todo, done,
                                 workers, threads, bar, progress)
            finally:
                if bar is not None:
                    bar.close()
        else:
            try:
                _run_chunks(todo, identity, chunk_size, workers, threads, journal, mhash, spec.n, bar,
                            scheduler)
            except OSError as e:
                if e.errno == 28:
                    raise OSError(28, disk_full_message(journal, "writing the journal")) from None
                raise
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
        from ._cluster import run_chunks_dask

        run_chunks_dask(scheduler, todo, identity, chunk_size, threads, store)
        return
    if workers == 1 or len(todo) == 1:
        _job_setup(identity, chunk_size, threads)
        for i in todo:
            store(_work(i))
        return
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ex = ProcessPoolExecutor(min(workers, len(todo)), mp_context=spawn_context(),
                             initializer=_worker_init, initargs=(identity, chunk_size, threads, os.getpid()))
    clean = False
    try:
        pending: set[Future] = set()
        queue = list(reversed(todo))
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


def _stream(path, journal, spec, identity, chunk_size, nchunks, mhash, todo, done, workers, threads,
            bar, progress) -> dict:
    """Integrate the chunks ``todo`` (local processes, or here with ``workers`` = 1) and write the
    final file at the same time; returns the status counts.

    Each finished chunk goes to a writer process (:func:`_stream_child`, forked like
    :func:`_write_isolated`) in row order, with the inputs the worker sampled (no second
    sampling), through a few slots of shared memory (:class:`ChunkRing`), and to the journal
    (atomically, as in :func:`_run_chunks`) while the writer writes it; chunks finished by an
    earlier run are read from the journal by the writer.  Out-of-order results wait in a window
    of a few chunks, so memory stays bounded whatever N is.  On any failure or interruption the
    temp file is removed and the journal kept: the same command resumes.
    """
    ctx, threaded = _writer_context()
    slot_rows = min(chunk_size, spec.n)
    window = 4 * workers + 2
    # the chunks' arrays reach the writer through shared memory: anonymous for a forked writer, a
    # file in the journal for a spawned one (larger chunks than the ring allows: pickled).  Where
    # the chunks are integrated in threads here, each is sampled and integrated in its own slot
    # (one per chunk in flight, and two for the writer: nothing is copied to hand a chunk over);
    # otherwise the results are copied into a few slots as they are handed over
    in_slots = _pieces_in_threads(identity, workers, len(todo))
    slots = _fast_flying(identity, chunk_size, workers, threads, window) + 2 if in_slots else RING_SLOTS
    if in_slots and not ring_fits(slot_rows, slots):
        in_slots, slots = False, RING_SLOTS
    ring = None
    if ring_fits(slot_rows, slots):
        try:
            ring = ChunkRing(slot_rows, slots, path=os.path.join(journal, "ring.tmp") if threaded else None)
        except OSError as e:
            if e.errno == 28:
                raise OSError(28, disk_full_message(journal, "writing the journal")) from None
            raise
    tmp = make_temp(path)
    data_r, data_w = ctx.Pipe(duplex=False)
    stat_r, stat_w = ctx.Pipe(duplex=False)
    writer = ctx.Process(target=_stream_child, name="moth-ocp-write",
                         args=(data_r, stat_w, tmp, journal, spec, identity, chunk_size, nchunks, mhash,
                               (data_w, stat_r), ring))
    writer.start()
    data_r.close()
    stat_w.close()
    state: dict = {"next": 0, "final": None, "free": list(range(ring.slots)) if ring else []}
    ready: dict[int, tuple] = {}
    wbar = progress_bar(spec.n, "writing", "row") if progress else None

    def drain(block: bool, until=None) -> None:
        """Take the writer's messages: progress, free ring slots, then its final ("ok", counts) or
        error.  block: wait for messages until ``until()`` holds (always: until the final one)."""
        while state["final"] is None and (block and not (until and until()) or stat_r.poll()):
            try:
                msg = stat_r.recv()
            except (EOFError, OSError):
                state["final"] = ("gone",)
                break
            if msg[0] == "progress":
                if wbar is not None:
                    wbar.update(msg[1])
            elif msg[0] == "free":
                state["free"].append(msg[1])
            else:
                state["final"] = msg
        if state["final"] is not None and state["final"][0] != "ok":
            writer.join(5)
            if state["final"][0] == "gone":
                raise _writer_died(tmp, writer.exitcode)
            raise _child_error(state["final"], tmp)

    def send(msg) -> None:
        drain(False)
        try:
            data_w.send(msg)
        except (BrokenPipeError, EOFError, OSError):
            drain(True)  # raises the writer's error
            raise _writer_died(tmp, writer.exitcode) from None

    slot_of: dict[int, int] = {}  # chunks integrated in a slot of the ring -> the slot

    def free_slot() -> int:
        """A slot of the ring the writer has handed back (waits for one)."""
        drain(True, until=lambda: bool(state["free"]))
        if not state["free"]:
            raise _writer_died(tmp, writer.exitcode)
        return state["free"].pop()

    def buffers(i: int, n: int):
        """A free slot's arrays for chunk ``i`` (n rows).  Never a deadlock: the slots outnumber
        the chunks in flight, so a full ring always holds a chunk already handed over, which the
        writer frees."""
        assert ring is not None  # only given to the chunks where there is a ring
        slot_of[i] = k = free_slot()
        return ring.view(k, n)

    def advance() -> None:
        while state["next"] < nchunks:
            i = state["next"]
            if i in done:
                send(("journal", i))
            elif i in ready:
                x0, u, xf, st = ready.pop(i)
                if ring is None:
                    send(("chunk", i, x0, u, xf, st))
                elif i in slot_of:  # already in its slot
                    send(("slot", i, slot_of.pop(i), len(x0)))
                else:  # copied into a free slot (the writer frees one once the chunk is in the file)
                    k = free_slot()
                    send(("slot", i, k, ring.put(k, x0, u, xf, st)))
            else:
                return
            state["next"] = i + 1

    def store(res) -> None:
        index, xf, status, digest, x0, u = res
        rows = _chunk_rows(index, chunk_size, spec.n)
        # to the writer first, then to the journal: the two overlap (the temp file is never trusted
        # by a resumed run, so a chunk it holds before its journal part does no harm); the part is
        # written even when the hand-over fails (a dead writer, Ctrl-C), so no computed chunk is lost
        ready[index] = (x0, u, xf, status)
        try:
            advance()
        finally:
            try:
                _write_part(journal, index, rows, xf, status, digest, mhash)
            except OSError as e:
                if e.errno == 28:
                    raise OSError(28, disk_full_message(journal, "writing the journal")) from None
                raise
        if bar is not None:
            bar.update(rows[1] - rows[0])

    committed = False
    try:
        advance()
        _run_chunks_ordered(todo, identity, chunk_size, workers, threads, store,
                            lambda: state["next"], window, buffers if in_slots else None)
        advance()
        if state["next"] != nchunks or ready:
            raise RuntimeError(f"internal error: {state['next']} of {nchunks} chunks sent to the writer")
        data_w.close()
        drain(True)
        writer.join()
        counts = state["final"][1]
        commit_file(tmp, path)
        committed = True
        return counts
    except BaseException as e:
        if writer.is_alive():
            writer.kill()
        writer.join()
        if _is_disk_full(e) and not (isinstance(e, OSError) and "journal" in str(e)):
            raise OSError(28, disk_full_message(path, "writing the final file")) from None
        raise
    finally:
        data_w.close()
        stat_r.close()
        if ring is not None:
            ring.close(remove=True)
        if wbar is not None:
            wbar.close()
        if not committed:
            remove_quietly(tmp)


def _pieces_in_threads(identity, workers: int, ntodo: int) -> bool:
    """Whether :func:`_run_chunks_ordered` integrates the chunks as pieces in threads."""
    return identity["method"] == "fast" and workers > 1 and ntodo > 1


def _fast_flying(identity, chunk_size: int, workers: int, threads: int, window: int) -> int:
    """Chunks in flight on the threaded fast path: 2 per worker, as for the processes of the
    reference method, or more where that leaves fewer than two pieces per thread (threads > 1),
    at most ``window``: memory stays a few chunks per worker."""
    pieces = -(-min(chunk_size, identity["n_rows"]) // SUB_CHUNK_ROWS)
    return min(window, max(2 * workers, -(-2 * workers * threads // pieces)))


def _run_chunks_ordered(todo, identity, chunk_size, workers, threads, store, next_needed, window,
                        buffers=None) -> None:
    """Compute the chunks ``todo`` (ascending) and call ``store`` with each result
    (index, xf, status, digest, x0, u); a chunk more than ``window`` chunks ahead of
    ``next_needed()`` (the writer's next chunk) waits, so results held out of order stay few.
    buffers: see :func:`_run_fast_pieces` (used where the chunks run as pieces in threads,
    :func:`_pieces_in_threads`).

    The fast method runs in ``workers x threads`` threads of this process (the compiled kernel
    releases the GIL): no process to spawn, no second import of the package, no copies between
    processes.  Its chunks are integrated in pieces of ``SUB_CHUNK_ROWS`` rows, each thread taking
    the next piece of any chunk, so that no core idles while another finishes a chunk (the end of
    the job included).  The reference method (CVODES through CasADi) uses spawned worker
    processes, one chunk each."""
    if workers == 1 or len(todo) == 1:  # one chunk at a time (a single chunk gets all the threads)
        _job_setup(identity, chunk_size, threads)
        for i in todo:
            store(_work_with_inputs(i, threads * workers if identity["method"] == "fast" else None))
        return
    if _pieces_in_threads(identity, workers, len(todo)):
        _run_fast_pieces(todo, identity, chunk_size, workers * threads, store, next_needed,
                         _fast_flying(identity, chunk_size, workers, threads, window), buffers)
        return
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ex = ProcessPoolExecutor(min(workers, len(todo)), mp_context=spawn_context(), initializer=_worker_init,
                             initargs=(identity, chunk_size, threads, os.getpid()))
    clean = False
    try:
        pending: set[Future] = set()
        queue = list(reversed(todo))
        while queue or pending:
            while queue and len(pending) < 2 * workers and queue[-1] - next_needed() < window:
                pending.add(ex.submit(_work_with_inputs, queue.pop()))
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in sorted(finished, key=lambda f: f.result()[0]):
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


def _run_fast_pieces(todo, identity, chunk_size, nthreads, store, next_needed, max_flying,
                     buffers=None) -> None:
    """The fast method's chunks ``todo`` in ``nthreads`` threads, as pieces (see
    :func:`_run_chunks_ordered`); at most ``max_flying`` chunks in flight, none more than that
    ahead of ``next_needed()``.  The main thread samples each chunk's inputs when it is queued and
    stores finished chunks in index order as they complete.  buffers(index, n): where chunk
    ``index``'s rows go (see :class:`_ChunkInFlight`), or None to allocate them."""
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    _job_setup(identity, chunk_size, 1)
    ex = ThreadPoolExecutor(nthreads, thread_name_prefix="moth-ocp-generate")
    clean = False
    try:
        flying: list[_ChunkInFlight] = []  # ascending index
        queue = list(reversed(todo))
        while queue or flying:
            while queue and len(flying) < max_flying and queue[-1] - next_needed() < max_flying:
                i = queue.pop()
                a, b = _chunk_rows(i, chunk_size, identity["n_rows"])
                c = _ChunkInFlight(i, None if buffers is None else buffers(i, b - a))
                c.submit(ex)
                flying.append(c)
            if not any(c.done() for c in flying):  # wait for a piece (of those still running)
                wait([f for c in flying for f in c.futures if not f.done()], return_when=FIRST_COMPLETED)
            for c in [c for c in flying if c.done()]:
                flying.remove(c)
                store(c.result())
        clean = True
    finally:
        ex.shutdown(wait=clean, cancel_futures=True)


def _stream_child(data_conn, stat_conn, tmp, journal, spec, identity, chunk_size, nchunks, mhash,
                  parent_ends=(), ring: ChunkRing | None = None) -> None:
    """The writer process of :func:`_stream`: chunks arrive in row order on ``data_conn``, their
    arrays in a slot of ``ring`` (sent back free on ``stat_conn`` once written) or, for chunks
    larger than a ring allows, in the message.

    parent_ends: the parent's ends of the two pipes, closed here first (a forked child inherits
    them): then a parent that dies (SIGKILL) gives EOF here and this process exits, the temp
    file being left for the next run to remove."""
    for c in parent_ends:
        try:
            c.close()
        except OSError:
            pass
    def source(i, rows):
        msg = data_conn.recv()
        if msg[0] == "journal" and msg[1] == i:
            return None  # read from the journal, checked against the seed's sample
        if msg[0] == "slot" and msg[1] == i and ring is not None and msg[3] == rows[1] - rows[0]:
            # written to the file straight from the slot, which goes back once the rows are out
            return (*ring.view(msg[2], msg[3]), lambda k=msg[2]: stat_conn.send(("free", k)))
        if msg[0] != "chunk" or msg[1] != i:
            raise RuntimeError(f"writer: expected chunk {i}, got {msg[:2]!r}")
        return (*msg[2:], None)

    _child_report(stat_conn, lambda: _write_file(tmp, journal, spec, identity, chunk_size, nchunks, mhash,
                                                 lambda m: stat_conn.send(("progress", m)), source))


def _writer_died(tmp, exitcode) -> ChildProcessError:
    """The error for a writer process that ended without a report (killed, out of memory, or it
    could not start)."""
    if exitcode is not None and exitcode < 0:
        import signal

        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        how = f"was killed by {name}" + (" (out of memory?)" if -exitcode == signal.SIGKILL else "")
    elif exitcode:
        how = f"exited with status {exitcode} (its error, if any, is above)"
    else:
        how = "stopped"
    return ChildProcessError(f"writing {tmp} failed: the writer process {how}; the finished chunks are "
                             "kept in the journal: run the same command again to resume")


def _child_error(msg, tmp) -> BaseException:
    """The exception for a writer process's error message (kind, errno, text)."""
    kind, errno_, text = msg
    if kind == "disk":
        return OSError(28, text)
    if kind == "KeyboardInterrupt":
        return KeyboardInterrupt()
    exc = {"ValueError": ValueError, "TypeError": TypeError, "FileNotFoundError": FileNotFoundError,
           "OSError": OSError}.get(kind, RuntimeError)
    if exc is OSError or exc is FileNotFoundError:
        return exc(errno_, text) if errno_ is not None else exc(text)
    return exc(f"writing {tmp}: {text}" if exc is RuntimeError else text)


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


def _remove_stale_temps(path: str) -> None:
    """Remove this output's temp files left by a killed run (ours only: regular files, our uid)."""
    d, base = os.path.split(path)
    for f in os.listdir(d):
        if (f.startswith(f".{base}.") and f.endswith(".tmp")) or f == base + ".tmp":  # (older name)
            p = os.path.join(d, f)
            try:
                st = os.lstat(p)
            except OSError:
                continue
            if os.path.isfile(p) and not os.path.islink(p) and st.st_uid == os.getuid():
                remove_quietly(p)


def _assemble(path, journal, spec, identity, chunk_size, nchunks, mhash, progress) -> dict:
    """Stream the journal into a fresh temp file in whole HDF5 chunks, fsync, rename.  Returns counts.

    The free space is checked first (uncompressed size: an upper bound); any failure while writing
    (ENOSPC included) closes and removes the temp file and keeps the journal, so the same command
    resumes once space is freed."""
    n = spec.n
    check_free_space(os.path.dirname(path), n * FILE_BYTES_PER_ROW + 2**20, f"the final file {path}")
    try:
        with committed_temp(path) as tmp:
            counts = _write_isolated(tmp, journal, spec, identity, chunk_size, nchunks, mhash, progress)
    except BaseException as e:
        if _is_disk_full(e):
            raise OSError(28, disk_full_message(path, "writing the final file")) from None
        raise
    return counts


def _child_report(conn, work) -> None:
    """In a forked writer: send ("ok", work()) or (kind, errno, message) of its exception on conn,
    then exit without interpreter teardown (h5py objects of a file whose flush failed crash it)."""
    try:
        conn.send(("ok", work()))
    except BaseException as e:  # noqa: BLE001 - reported to the parent
        errno_ = getattr(e, "errno", None)
        kind = "disk" if _is_disk_full(e) else type(e).__name__
        try:
            conn.send((kind, errno_, str(e)))
        except BaseException:  # noqa: BLE001
            pass
    finally:
        conn.close()
        os._exit(0)


def _write_child(conn, tmp, journal, spec, identity, chunk_size, nchunks, mhash) -> None:
    _child_report(conn, lambda: _write_file(tmp, journal, spec, identity, chunk_size, nchunks, mhash,
                                            lambda m: conn.send(("progress", m))))


def _writer_context():
    """(multiprocessing context, spawned) for a writer process: forked, or spawned when JAX or
    torch threads run here (forking them can deadlock).  ValueError where there is no fork."""
    import multiprocessing as mp

    if any(m in sys.modules for m in ("jax", "torch")):
        return spawn_context(), True
    return mp.get_context("fork"), False


def _write_isolated(tmp, journal, spec, identity, chunk_size, nchunks, mhash, progress) -> dict:
    """:func:`_write_file` in a child process (forked; spawned when JAX or torch threads run here):
    an HDF5 write that fails (a full disk) can
    leave h5py in a state that crashes the interpreter (SIGSEGV) when its objects are freed; in a
    child, that cannot take this process down, and the error comes back as an exception."""
    args = (tmp, journal, spec, identity, chunk_size, nchunks, mhash)
    bar = None
    if progress:
        bar = progress_bar(spec.n, "writing", "row")
    try:
        ctx, _ = _writer_context()
    except ValueError:  # pragma: no cover - no fork (not POSIX): write here
        try:
            return _write_file(*args, None if bar is None else bar.update)
        finally:
            if bar is not None:
                bar.close()
    r, w = ctx.Pipe(duplex=False)
    p = ctx.Process(target=_write_child, args=(w, *args), name="moth-ocp-write")
    p.start()
    w.close()
    try:
        msg = None
        while True:
            try:
                msg = r.recv()
            except EOFError:
                msg = None
                break
            if msg[0] != "progress":
                break
            if bar is not None:
                bar.update(msg[1])
        p.join()
    except BaseException:
        p.kill()
        p.join()
        raise
    finally:
        r.close()
        if bar is not None:
            bar.close()
    if msg is not None and msg[0] == "ok":
        return msg[1]
    if msg is None:
        raise _writer_died(tmp, p.exitcode)
    kind, errno_, text = msg
    if kind == "disk":
        raise OSError(28, text)
    if kind == "KeyboardInterrupt":
        raise KeyboardInterrupt
    exc = {"ValueError": ValueError, "TypeError": TypeError, "FileNotFoundError": FileNotFoundError,
           "OSError": OSError}.get(kind, RuntimeError)
    if exc is OSError or exc is FileNotFoundError:
        raise exc(errno_, text) if errno_ is not None else exc(text)
    raise exc(text)


def _is_disk_full(e: BaseException) -> bool:
    if isinstance(e, OSError) and e.errno == 28:
        return True
    text = str(e).lower()
    return isinstance(e, (OSError, RuntimeError)) and ("no space" in text or "errno = 28" in text
                                                       or "file write failed" in text)


def _release_space(f) -> None:
    try:
        os.ftruncate(f.id.get_vfd_handle(), 0)
    except Exception:  # noqa: BLE001 - best effort, the error being handled is re-raised
        pass


def _write_file(tmp, journal, spec, identity, chunk_size, nchunks, mhash, report=None, source=None) -> dict:
    """Write the dataset file ``tmp`` from the journal; ``report(rows)`` after each slab.

    source(i, rows): the chunk's (x0, u, xf, status, release) when it is given (the streaming
    writer), or None to read it from the journal and check it against the seed's sample (the
    default).  release: None, or a callable run once the chunk's rows are no longer needed (rows
    the next slab still waits for are copied first): the arrays may be views of shared memory."""
    import h5py  # here, not at the top: the parent of a forked writer never loads it

    n = spec.n
    H = min(n, H5_CHUNK_ROWS)
    counts = np.zeros(3, dtype=np.int64)
    with h5py.File(tmp, "w") as f:
        try:
            # floats are stored chunked but not compressed: shuffle + gzip saves only 10-20 % on
            # these random numbers and costs more CPU than the integration's 10 % (issue 12)
            fkw = dict(track_times=False)
            kw = dict(compression="gzip", compression_opts=1, shuffle=True, track_times=False)
            dsets = {k: f.create_dataset(k, shape=(n, c), dtype=np.float64, chunks=(H, c), **fkw)
                     for k, c in _DATASETS.items()}
            dsets["status"] = f.create_dataset("status", shape=(n,), dtype=np.int8, chunks=(H,), **kw)
            for k, (names, units) in {"x0": (STATE_NAMES, STATE_UNITS), "xf": (STATE_NAMES, STATE_UNITS),
                                      "u": (CONTROL_NAMES, CONTROL_UNITS)}.items():
                dsets[k].attrs["columns"] = list(names)
                dsets[k].attrs["units"] = list(units)
            dsets["status"].attrs["codes"] = json.dumps({v: k for k, v in _STATUS_NAMES.items()})
            # dimension scales: xarray (h5netcdf) sees row, state and control (moth_ocp.data._convention)
            add_dimensions(f, {"row": n, "state": STATE_NAMES, "control": CONTROL_NAMES})
            for k, dims in (("x0", ("row", "state")), ("xf", ("row", "state")), ("u", ("row", "control")),
                            ("status", ("row",))):
                attach(dsets[k], dims)
            buf: dict[str, list] = {k: [] for k in dsets}
            written = 0
            buffered = 0

            def flush(upto_all: bool):
                nonlocal written, buffered
                while buffered >= H or (upto_all and buffered > 0):
                    m = min(H, buffered)
                    for k in dsets:
                        a = buf[k][0] if len(buf[k]) == 1 else np.concatenate(buf[k])
                        dsets[k][written:written + m] = a[:m]
                        buf[k] = [a[m:]]
                    written += m
                    buffered -= m
                    if report is not None:
                        report(m)

            for i in range(nchunks):
                rows = _chunk_rows(i, chunk_size, n)
                given = None if source is None else source(i, rows)
                release = None
                if given is None:
                    d = _read_part(journal, i, rows, mhash)
                    x0, u = sample_inputs(spec.seed, spec.ranges, *rows)
                    if not np.array_equal(_digest(x0, u), d["digest"]):
                        raise ValueError(f"journal part {_part_path(journal, i)}: its inputs differ from "
                                         "the seed's sample (was the journal written by another numpy?)")
                else:
                    x0, u, xf, st, release = given
                    d = {"xf": xf, "status": st}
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
                before = written
                flush(False)
                if release is not None:
                    for k in buf:  # what the next slab still needs (no rows when chunks fill slabs)
                        buf[k] = [np.array(a) for a in buf[k]]
                    release()
                if source is not None and written > before:
                    # streaming: push each slab to disk as it comes, so that the final fsync
                    # waits for one slab only (it waited for up to eight, 40-50 ms on 2 cores)
                    os.fdatasync(f.id.get_vfd_handle())
            flush(True)
            assert written == n
            attrs = _root_attrs(spec, identity)
            attrs["status_counts"] = json.dumps({_STATUS_NAMES[c]: int(counts[c]) for c in range(3)})
            for k, v in attrs.items():
                f.attrs[k] = v
            f.flush()  # a full disk fails here, inside the try, not in close()
        except BaseException:
            # free the space first (the file is discarded): HDF5 can then close the file
            # cleanly; a file left open after a failed flush crashes the interpreter at exit
            _release_space(f)
            raise
    return {_STATUS_NAMES[c]: int(counts[c]) for c in range(3)}


def _output_matches(path: str, identity: dict) -> bool:
    try:
        with open_dataset(path) as ds:
            return ds.identity() == identity
    except (OSError, ValueError, TypeError):
        return False
