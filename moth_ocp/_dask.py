"""Scale-out on a Dask distributed cluster (``--scheduler tcp://HOST:8786``).

Dataset generation: the job's work chunks (the seeded, fixed-size units of the journal in
``_datasets``) become Dask tasks; each returns (index, xf, status, digest) to the client, which
writes the journal part exactly as the local pool does.  A chunk's rows depend only on the seed and
its index, so the file is bit-identical whatever the cluster's size or the order in which chunks
finish.  A worker lost mid-job costs only the chunks it was computing: the scheduler reruns them on
another worker, and every index is stored once (an atomic ``os.replace`` of the part file).  The
client keeps about two chunks per worker thread in flight, so memory stays bounded for any N.
Workers need this package at the same version (checked per task) but no shared filesystem.

Monte Carlo: each batch of networks becomes a task running ``nets._montecarlo.run_montecarlo`` for
that batch only; the worker loads the dataset itself (same path and split settings) and writes its
batch file atomically into the output directory, so that directory and the dataset must be on a
filesystem shared with the workers.  Network i's initialisation and batch order depend only on i
and the seeds, so the results do not depend on the cluster.

Without a scheduler nothing here is used: generation runs on local processes.
"""

from __future__ import annotations

import os
from collections.abc import Callable

__all__ = ["connect", "chunk_task", "run_chunks_dask", "montecarlo_dask"]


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
    from . import __version__

    if version != __version__:
        raise RuntimeError(f"worker has moth_ocp {__version__}, the job needs {version}: results could "
                           "differ; install the same version on every worker")


def chunk_task(identity: dict, chunk_size: int, threads: int, index: int):
    """Integrate work chunk ``index`` of a dataset job on a worker -> (index, xf, status, digest)."""
    from ._datasets import _chunk_rows, _digest, _integrate, sample_inputs
    from ._params import MothParams, SamplingRanges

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


# ---------------------------------------------------------------------------------------------
# Monte Carlo
# ---------------------------------------------------------------------------------------------
_SPLITS: dict = {}


def _mc_splits(data_args: dict):
    key = tuple(sorted(data_args.items()))
    if key not in _SPLITS:
        from nets._data import load_data
        from nets._sequence import Splits

        _SPLITS.clear()
        _SPLITS[key] = Splits.from_data(load_data(data_args["path"], test_fraction=data_args["test_fraction"],
                                                  val_fraction=data_args["val_fraction"],
                                                  max_rows=data_args["max_rows"]))
    return _SPLITS[key]


def _mc_task(version: str, data_args: dict, out_dir: str, mlp, tc, pc, mc, data_info: dict,
             batch: int) -> str:
    import io

    from nets._montecarlo import run_montecarlo

    _check_version(version)
    paths = run_montecarlo(_mc_splits(data_args), out_dir, mlp, tc, pc, mc, data_info=data_info,
                           progress=False, log=io.StringIO(), batches=[batch])
    return str(paths[batch])


def montecarlo_dask(scheduler, data_args: dict, out_dir, mlp, tc, pc, mc, *, splits=None,
                    data_info: dict | None = None, log=None) -> list:
    """Run (or resume) a Monte Carlo study with one Dask task per unfinished batch.

    data_args: {path, test_fraction, val_fraction, max_rows}: how workers load the dataset (the
    path must be valid on the workers).  splits: the client's own copy, used only to write and
    check the manifest here first.  Returns the batch paths, as ``run_montecarlo``.
    """
    import sys
    from pathlib import Path

    from distributed import as_completed

    from nets._montecarlo import run_montecarlo

    from . import __version__

    log = log or sys.stderr
    out = Path(out_dir).resolve()
    data_args = dict(data_args, path=str(Path(data_args["path"]).resolve()))
    if splits is None:
        splits = _mc_splits(data_args)
    # write / check the manifest here (no batch computed); then the workers only read it
    paths = run_montecarlo(splits, out, mlp, tc, pc, mc, data_info=data_info, progress=False, log=log,
                           batches=[])
    client, owned = connect(scheduler)
    try:
        futs = [client.submit(_mc_task, __version__, data_args, str(out), mlp, tc, pc, mc, data_info, b,
                              pure=False, key=f"moth-ocp-mc-batch-{b}-{os.urandom(6).hex()}")
                for b in range(mc.n_batches)]
        for fut in as_completed(futs):
            print(f"{Path(fut.result()).name}: done", file=log)
    finally:
        if owned:
            client.close()
    return paths
