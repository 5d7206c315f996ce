"""Persistent dataset-generation jobs for the HTTP service: a SQLite job store and the job runner.

A service data directory ``DIR`` holds::

    DIR/jobs.sqlite            the job table (SQLite, WAL mode): every job ever submitted
    DIR/datasets/<id>.h5       a job's dataset (journal ``<id>.h5.parts/`` while it is generated)
    DIR/logs/<id>.log          stderr of the job's process
    DIR/networks/<name>.h5     stored networks served by POST /inverse (see ``_service``)
    DIR/server.lock            flock held by the running server (one server per directory)

A job is ``queued`` -> ``running`` -> ``done`` or ``failed``.  A job process that dies without
reporting an error (killed, out of memory) is queued again, up to ``max_attempts`` attempts in
all; a job that fails for good has its journal and partial files removed.  Finished and failed
jobs are removed with their files ``retention_s`` after they ended; ``DELETE /datasets/{id}``
(:meth:`JobRunner.cancel`) stops a job and removes it at once.  Each running job is a separate
process (``python -m moth_ocp.service DIR ID``) that calls :func:`moth_ocp.data.generate_dataset`,
which journals every finished chunk; a process killed at any point (server SIGKILL, SIGTERM,
power loss) loses at most the chunks in flight.  When a server starts, every job that is still
``queued`` or ``running`` in the table is started again and resumes from its journal, so the
finished file is byte-identical to an uninterrupted ``generate_dataset`` of the same spec.
A job process whose server dies exits within about a second (it watches its parent).
"""

from __future__ import annotations

import builtins
import json
import os
import shutil
import sqlite3
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .._util import FileLock, watch_parent

if TYPE_CHECKING:  # the data layer loads when a job runs
    from ..data import DatasetSpec

__all__ = ["Job", "JobStore", "JobRunner", "STATES", "spec_to_doc", "doc_to_spec", "job_progress",
           "dataset_path", "remove_job_files", "ServerLock"]

STATES = ("queued", "running", "done", "failed")
ACTIVE = ("queued", "running")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT UNIQUE NOT NULL,
    spec TEXT NOT NULL,
    chunk_size INTEGER NOT NULL,
    state TEXT NOT NULL,
    created REAL NOT NULL,
    started REAL,
    finished REAL,
    attempts INTEGER NOT NULL DEFAULT 0,
    error TEXT,
    counts TEXT
)
"""


def spec_to_doc(spec: DatasetSpec) -> dict:
    """A :class:`DatasetSpec` as JSON-able dict (what the job table stores)."""
    return {"n": spec.n, "seed": spec.seed, "params": spec.params.to_dict(), "ranges": spec.ranges.to_dict(),
            "method": spec.method, "rtol": spec.rtol, "atol": spec.atol}


def doc_to_spec(doc: dict) -> DatasetSpec:
    """Inverse of :func:`spec_to_doc` (validated again by DatasetSpec)."""
    from ..data import DatasetSpec
    from ..model import MothParams, SamplingRanges

    return DatasetSpec(n=int(doc["n"]), seed=int(doc["seed"]), params=MothParams.from_dict(doc["params"]),
                       ranges=SamplingRanges.from_dict(doc["ranges"]), method=doc["method"],
                       rtol=doc["rtol"], atol=doc["atol"])


@dataclass(frozen=True)
class Job:
    """One row of the job table.  Times are UNIX seconds; counts maps Status names to row counts."""

    id: str
    spec: dict
    chunk_size: int
    state: str
    created: float
    started: float | None
    finished: float | None
    attempts: int
    error: str | None
    counts: dict | None

    @property
    def n_chunks(self) -> int:
        return -(-int(self.spec["n"]) // self.chunk_size)


def _job(row: sqlite3.Row) -> Job:
    return Job(id=row["id"], spec=json.loads(row["spec"]), chunk_size=int(row["chunk_size"]),
               state=row["state"], created=row["created"], started=row["started"], finished=row["finished"],
               attempts=int(row["attempts"]), error=row["error"],
               counts=None if row["counts"] is None else json.loads(row["counts"]))


def dataset_path(data_dir: str, job_id: str) -> str:
    """Where job ``job_id`` writes its dataset."""
    return os.path.join(data_dir, "datasets", f"{job_id}.h5")


def remove_job_files(data_dir: str, job_id: str, *, keep_file: bool = False, keep_log: bool = False) -> None:
    """Remove a job's journal, temp files and (unless kept) its dataset and log."""
    path = dataset_path(data_dir, job_id)
    shutil.rmtree(path + ".parts", ignore_errors=True)
    d = os.path.dirname(path)
    base = os.path.basename(path)
    try:
        names = os.listdir(d)
    except OSError:
        names = []
    for f in names:
        if (f.startswith(f".{base}.") and f.endswith(".tmp")) or f == base + ".tmp":
            _unlink(os.path.join(d, f))
    if not keep_file:
        _unlink(path)
    if not keep_log:
        _unlink(os.path.join(data_dir, "logs", f"{job_id}.log"))
        _unlink(os.path.join(data_dir, "logs", f"{job_id}.lock"))


def _unlink(p: str) -> None:
    try:
        os.unlink(p)
    except OSError:
        pass


class JobStore:
    """The job table in ``DIR/jobs.sqlite``.  Thread- and process-safe (a connection per call)."""

    def __init__(self, data_dir: str):
        self.data_dir = os.path.abspath(os.fspath(data_dir))
        for sub in ("datasets", "logs", "networks"):
            os.makedirs(os.path.join(self.data_dir, sub), exist_ok=True)
        self.path = os.path.join(self.data_dir, "jobs.sqlite")
        with self._connect() as con:
            con.execute("PRAGMA journal_mode=WAL")
            con.execute(_SCHEMA)

    def _connect(self) -> _Closing:
        con = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
        con.row_factory = sqlite3.Row
        con.execute("PRAGMA synchronous=FULL")  # a job the client was told about survives power loss
        return _Closing(con)

    def create(self, spec: DatasetSpec, chunk_size: int) -> Job:
        """Record a new queued job for a DatasetSpec; returns it (a fresh random id)."""
        job_id = uuid.uuid4().hex[:16]
        doc = json.dumps(spec_to_doc(spec), sort_keys=True)
        with self._connect() as con:
            con.execute("INSERT INTO jobs (id, spec, chunk_size, state, created) "
                        "VALUES (?, ?, ?, 'queued', ?)", (job_id, doc, int(chunk_size), time.time()))
        job = self.get(job_id)
        assert job is not None  # inserted just above
        return job

    def get(self, job_id: str) -> Job | None:
        with self._connect() as con:
            row = con.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return None if row is None else _job(row)

    def list(self, states: tuple[str, ...] | None = None, limit: int | None = None,
             offset: int = 0) -> list[Job]:
        """Jobs in submission order (optionally only those in ``states``; ``limit`` from ``offset``)."""
        q, args = "SELECT * FROM jobs", []
        if states:
            q += f" WHERE state IN ({', '.join('?' * len(states))})"
            args = list(states)
        q += " ORDER BY seq"
        if limit is not None or offset:
            q += f" LIMIT {-1 if limit is None else int(limit)} OFFSET {int(offset)}"
        with self._connect() as con:
            return [_job(r) for r in con.execute(q, args).fetchall()]

    def count(self) -> int:
        with self._connect() as con:
            return int(con.execute("SELECT COUNT(*) FROM jobs").fetchone()[0])

    def pending_totals(self) -> tuple[int, int]:
        """(jobs queued or running, their rows in all)."""
        with self._connect() as con:
            rows = con.execute("SELECT spec FROM jobs WHERE state IN ('queued', 'running')").fetchall()
        return len(rows), sum(int(json.loads(r["spec"])["n"]) for r in rows)

    def delete(self, job_id: str) -> None:
        with self._connect() as con:
            con.execute("DELETE FROM jobs WHERE id = ?", (job_id,))

    def requeue(self, job_id: str, note: str) -> None:
        """Back to ``queued`` after its process died (attempts are kept)."""
        with self._connect() as con:
            con.execute("UPDATE jobs SET state = 'queued', error = ? WHERE id = ?", (note[-2000:], job_id))

    def expired(self, before: float) -> builtins.list[str]:  # `list` is the method above
        """Ids of done/failed jobs that ended before ``before`` (UNIX seconds)."""
        with self._connect() as con:
            rows = con.execute("SELECT id FROM jobs WHERE state IN ('done', 'failed') AND finished < ?",
                               (before,)).fetchall()
        return [r["id"] for r in rows]

    def state_counts(self) -> dict:
        with self._connect() as con:
            rows = con.execute("SELECT state, COUNT(*) AS k FROM jobs GROUP BY state").fetchall()
        out = dict.fromkeys(STATES, 0)
        out.update({r["state"]: int(r["k"]) for r in rows})
        return out

    def mark_running(self, job_id: str) -> None:
        with self._connect() as con:
            con.execute("UPDATE jobs SET state = 'running', started = ?, attempts = attempts + 1 "
                        "WHERE id = ?", (time.time(), job_id))

    def mark_done(self, job_id: str, counts: dict) -> None:
        with self._connect() as con:
            con.execute("UPDATE jobs SET state = 'done', finished = ?, error = NULL, counts = ? WHERE id = ?",
                        (time.time(), json.dumps(counts), job_id))

    def mark_failed(self, job_id: str, error: str) -> None:
        with self._connect() as con:
            con.execute("UPDATE jobs SET state = 'failed', finished = ?, error = ? WHERE id = ?",
                        (time.time(), error[-2000:], job_id))


class _Closing:
    """sqlite3.Connection as a context manager that also closes (the stdlib one only commits)."""

    def __init__(self, con: sqlite3.Connection):
        self.con = con

    def __enter__(self) -> sqlite3.Connection:
        return self.con

    def __exit__(self, *exc) -> None:
        self.con.close()


def job_progress(store: JobStore, job: Job) -> dict:
    """{rows_done, rows_total, chunks_done, chunks_total, fraction} of a job, read from its journal."""
    n, total = int(job.spec["n"]), job.n_chunks
    if job.state == "done":
        return {"rows_done": n, "rows_total": n, "chunks_done": total, "chunks_total": total, "fraction": 1.0}
    from ..data import finished_chunks

    idx = finished_chunks(dataset_path(store.data_dir, job.id) + ".parts", total)
    rows = sum(min(n, (i + 1) * job.chunk_size) - i * job.chunk_size for i in idx)
    return {"rows_done": rows, "rows_total": n, "chunks_done": len(idx), "chunks_total": total,
            "fraction": rows / n}


class ServerLock:
    """Exclusive flock on ``DIR/server.lock``: one server per data directory (released on exit)."""

    def __init__(self, data_dir: str):
        self.path = os.path.join(data_dir, "server.lock")
        self._lock = FileLock(self.path, f"another moth-ocp server is using {data_dir} (lock {self.path})")
        self.fd: int | None = self._lock.fd
        assert self.fd is not None  # FileLock(create=True) holds an open descriptor
        os.ftruncate(self.fd, 0)
        os.write(self.fd, f"{os.getpid()}\n".encode())

    def release(self) -> None:
        self._lock.release()
        self.fd = None


# ---------------------------------------------------------------------------------------------
# the runner (a thread in the server) and the job process
# ---------------------------------------------------------------------------------------------
class JobRunner:
    """Starts queued/unfinished jobs as child processes (at most ``max_parallel`` at a time) and
    records their outcome.  ``workers``/``threads``/``scheduler`` go to generate_dataset (they do not
    change the file).  ``nice``: niceness increment of job processes, so the API stays responsive.
    ``max_attempts``: a job whose process died (a signal, not a reported error) is started again
    until it has had this many attempts.  ``retention_s``: done/failed jobs and their files are
    removed this long after they ended (checked every ``sweep_s``).
    """

    def __init__(self, store: JobStore, *, max_parallel: int = 1, workers: int = 1, threads: int = 1,
                 scheduler: str | None = None, nice: int = 5, poll_s: float = 0.2, max_attempts: int = 3,
                 retention_s: float = 7 * 86400.0, sweep_s: float = 60.0):
        self.store = store
        self.max_attempts, self.retention_s, self.sweep_s = max_attempts, retention_s, sweep_s
        self._last_sweep = 0.0
        self._lock = threading.RLock()
        self.max_parallel, self.workers, self.threads = max_parallel, workers, threads
        self.scheduler, self.nice, self.poll_s = scheduler, nice, poll_s
        self.procs: dict[str, subprocess.Popen] = {}
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="moth-ocp-jobs", daemon=True)
        self._thread.start()

    def wake(self) -> None:
        """Look for new jobs now (after a submission)."""
        self._wake.set()

    def stop(self, timeout: float = 10.0) -> None:
        """Stop the loop and terminate the job processes; their jobs stay unfinished and resume later."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
        for p in list(self.procs.values()):
            if p.poll() is None:
                p.terminate()
        deadline = time.monotonic() + timeout
        for p in list(self.procs.values()):
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.procs.clear()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._step()
            except Exception as e:  # keep the runner alive; the failure is in the server log
                print(f"moth-ocp serve: job runner error: {e!r}", file=sys.stderr)
            self._wake.wait(self.poll_s)
            self._wake.clear()

    def cancel(self, job_id: str) -> str | None:
        """Stop job ``job_id`` if it runs, remove it from the table and remove its files.  Returns
        the state it had (None if unknown)."""
        with self._lock:
            job = self.store.get(job_id)
            p = self.procs.pop(job_id, None)
            if p is not None and p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
            self.store.delete(job_id)
            remove_job_files(self.store.data_dir, job_id)
        return None if job is None else job.state

    def _sweep(self) -> None:
        now = time.time()
        if now - self._last_sweep < self.sweep_s:
            return
        self._last_sweep = now
        for job_id in self.store.expired(now - self.retention_s):
            self.store.delete(job_id)
            remove_job_files(self.store.data_dir, job_id)

    def _step(self) -> None:
        with self._lock:
            self._sweep()
            self._step_locked()

    def _step_locked(self) -> None:
        for job_id, p in list(self.procs.items()):
            rc = p.poll()
            if rc is None:
                continue
            del self.procs[job_id]
            if self._stop.is_set():
                return
            self._finish(job_id, rc)
        free = self.max_parallel - len(self.procs)
        if free <= 0 or self._stop.is_set():
            return
        for job in self.store.list(ACTIVE):
            if free <= 0:
                break
            if job.id in self.procs:
                continue
            self._launch(job)
            free -= 1

    def _launch(self, job: Job) -> None:
        cmd = [sys.executable, "-m", "moth_ocp.service", self.store.data_dir, job.id,
               "--workers", str(self.workers), "--threads", str(self.threads), "--nice", str(self.nice)]
        if self.scheduler:
            cmd += ["--scheduler", self.scheduler]
        log = open(os.path.join(self.store.data_dir, "logs", f"{job.id}.log"), "ab")  # noqa: SIM115
        try:
            self.procs[job.id] = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log,
                                                  stderr=subprocess.STDOUT, close_fds=True)
        finally:
            log.close()
        self.store.mark_running(job.id)

    def _finish(self, job_id: str, rc: int) -> None:
        if rc == 0:
            from ..data import open_dataset

            try:
                with open_dataset(dataset_path(self.store.data_dir, job_id)) as ds:
                    counts = ds.status_counts()
            except (OSError, ValueError) as e:
                self.store.mark_failed(job_id, f"the job process ended but its file is unreadable: {e}")
                return
            self.store.mark_done(job_id, counts)
            return
        job = self.store.get(job_id)
        if job is None:
            return
        tail = self._log_tail(job_id)
        if rc != 2 and job.attempts < self.max_attempts:  # died (signal, OOM), not a reported error
            self.store.requeue(job_id, f"attempt {job.attempts} ended with status {rc} ({tail}); "
                                       "started again")
            return
        self.store.mark_failed(job_id, f"job process exited with status {rc} after {job.attempts} "
                                       f"attempt(s): {tail}")
        remove_job_files(self.store.data_dir, job_id, keep_log=True)  # the journal holds disk

    def _log_tail(self, job_id: str, nbytes: int = 1500) -> str:
        path = os.path.join(self.store.data_dir, "logs", f"{job_id}.log")
        try:
            with open(path, "rb") as fh:
                fh.seek(0, os.SEEK_END)
                fh.seek(max(0, fh.tell() - nbytes))
                lines = fh.read().decode(errors="replace").strip().splitlines()
        except OSError:
            return "(no log)"
        errs = [ln for ln in lines if ln.startswith("error:")]
        return (errs[-1] if errs else lines[-1] if lines else "(empty log)")[:1000]


def _watch_parent() -> None:
    """Exit this process soon after its parent (the server) dies, so a restarted server can resume."""
    watch_parent(exit_code=70, interval=0.25, kill_with_parent=True)  # started by the job runner thread


def _lock_job(data_dir: str, job_id: str, wait_s: float = 60.0) -> FileLock:
    """Exclusive flock per job (waits for a dying previous process of the same job)."""
    return FileLock(os.path.join(data_dir, "logs", f"{job_id}.lock"),
                    f"job {job_id} is being run by another process", wait_s=wait_s)


def run_job(data_dir: str, job_id: str, *, workers: int = 1, threads: int = 1,
            scheduler: str | None = None) -> int:
    """Generate (or resume) job ``job_id``'s dataset in this process.  Returns an exit status."""
    from ..data import generate_dataset
    from ..data import output_matches as _output_matches

    store = JobStore(data_dir)
    job = store.get(job_id)
    if job is None:
        print(f"error: no job {job_id} in {store.path}", file=sys.stderr)
        return 2
    _lock = _lock_job(store.data_dir, job_id)  # held until this process exits
    spec = doc_to_spec(job.spec)
    path = dataset_path(store.data_dir, job_id)
    complete = not os.path.exists(path + ".parts") and _output_matches(path, spec.identity())
    if os.path.exists(path) and complete:
        print(f"{path}: already complete", file=sys.stderr)
        return 0
    kw: dict[str, Any] = {"scheduler": scheduler} if scheduler else {}
    res = generate_dataset(path, spec, chunk_size=job.chunk_size, workers=workers, threads=threads,
                           overwrite=True, log=lambda m: print(m, file=sys.stderr, flush=True), **kw)
    print(f"{path}: {res.n_rows} rows, {res.chunks_computed} chunks computed, {res.chunks_resumed} resumed, "
          f"{res.elapsed_s:.1f} s", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m moth_ocp.service", description="run one service job")
    ap.add_argument("data_dir")
    ap.add_argument("job_id")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--nice", type=int, default=0, help="niceness increment of this process")
    args = ap.parse_args(argv)
    if args.nice > 0:
        os.nice(args.nice)
    _watch_parent()
    print(f"job {args.job_id}: process {os.getpid()} started {time.strftime('%Y-%m-%d %H:%M:%S')}",
          file=sys.stderr, flush=True)
    try:
        return run_job(args.data_dir, args.job_id, workers=args.workers, threads=args.threads,
                       scheduler=args.scheduler)
    except (ValueError, TypeError, OSError, KeyError, RuntimeError) as e:
        print(f"error: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
        return 2


if __name__ == "__main__":
    sys.exit(main())
