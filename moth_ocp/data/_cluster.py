"""Dataset generation on a Dask distributed cluster (``generate_dataset(scheduler=...)``,
``--scheduler tcp://HOST:8786``).

The job's work chunks (the seeded, fixed-size units of the journal) become Dask tasks; each returns
(index, xf, status, digest) to the client, which writes the journal part exactly as the local pool
does.  A chunk's rows depend only on the seed and its index, so the file is bit-identical whatever
the cluster's size or the order in which chunks finish.  A worker lost mid-job costs only the
chunks it was computing: the scheduler reruns them on another worker, and every index is stored
once (an atomic ``os.replace`` of the part file).  The client keeps about two chunks per worker
thread in flight, so memory stays bounded for any N.  Workers need this package at the same
version (checked per task) but no shared filesystem.  ``dask.distributed`` is imported only here,
and only when a scheduler is given.
"""

from __future__ import annotations

import os
from collections.abc import Callable

from .._version import __version__
from ..model import MothParams, SamplingRanges
from ._spec import _digest, sample_inputs
from ._worker import _chunk_rows, _integrate

__all__ = ["connect", "chunk_task", "run_chunks_dask", "check_version"]


def connect(scheduler, timeout: float = 30.0):
    """(client, owned): a ``distributed.Client`` for an address (owned: close it after) or the
    Client/LocalCluster given."""
    try:
        from distributed import Client
    except ImportError as e:
        raise ValueError(f"--scheduler needs dask.distributed ({e}); pip install 'moth-ocp[dask]'") from None
    if isinstance(scheduler, Client):
        return scheduler, False
    if hasattr(scheduler, "scheduler_address"):  # a LocalCluster or another Cluster object
        return Client(scheduler, timeout=timeout), True
    if not isinstance(scheduler, str) or not scheduler.strip():
        raise ValueError(f"scheduler must be an address like tcp://HOST:8786, got {scheduler!r}")
    try:
        return Client(scheduler.strip(), timeout=timeout), True
    except (OSError, TimeoutError) as e:
        raise OSError(f"cannot reach the Dask scheduler at {scheduler} ({e})") from None


def _check_version(version: str) -> None:
    if version != __version__:
        raise RuntimeError(f"worker has moth_ocp {__version__}, the job needs {version}: results could "
                           "differ; install the same version on every worker")


def chunk_task(identity: dict, chunk_size: int, threads: int, index: int):
    """Integrate work chunk ``index`` of a dataset job on a worker -> (index, xf, status, digest)."""
    _check_version(identity["package_version"])
    start, stop = _chunk_rows(index, chunk_size, identity["n_rows"])
    x0, u = sample_inputs(identity["seed"], SamplingRanges.from_dict(identity["ranges"]), start, stop)
    xf, status = _integrate(x0, u, MothParams.from_dict(identity["params"]), identity["method"],
                            identity["rtol"], identity["atol"], threads)
    return index, xf, status, _digest(x0, u)


def _slots(client) -> int:
    try:
        info = client.scheduler_info()
        return max(1, sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values()))
    except Exception:  # the scheduler is briefly unreachable: keep a small window
        return 1


def run_chunks_dask(scheduler, todo: list[int], identity: dict, chunk_size: int, threads: int,
                    store: Callable, *, retries: int = 1) -> None:
    """Compute chunks ``todo`` on the cluster; ``store((index, xf, status, digest))`` runs here, in
    the client, once per chunk.  Raises the task's exception when a chunk fails ``retries + 1`` times
    (a worker dying counts against the scheduler's ``allowed-failures`` instead)."""
    from distributed import as_completed

    if not todo:
        return
    client, owned = connect(scheduler)
    futures = []
    try:
        queue = list(reversed(todo))
        ac = as_completed()

        def submit() -> None:
            i = queue.pop()
            fut = client.submit(chunk_task, identity, chunk_size, threads, i, pure=False, retries=retries,
                                key=f"moth-ocp-chunk-{i}-{os.urandom(6).hex()}")
            futures.append(fut)
            ac.add(fut)

        for _ in range(min(len(queue), 2 * _slots(client))):
            submit()
        for fut in ac:
            res = fut.result()
            store(res)
            fut.release()
            target = 2 * _slots(client)
            while queue and ac.count() < target:
                submit()
    finally:
        for f in futures:
            if not f.done():
                f.cancel()
        if owned:
            client.close()


check_version = _check_version
