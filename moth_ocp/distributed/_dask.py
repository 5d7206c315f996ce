"""Scale-out on a Dask distributed cluster (``--scheduler tcp://HOST:8786``).

Dataset generation: the chunk backend lives with the data (``moth_ocp.data``, ``data/_cluster.py``,
re-exported here as ``run_chunks_dask``), since ``generate_dataset(scheduler=...)`` is part of the
data API and the data layer must not import this one.

Monte Carlo: each batch of networks becomes a task running ``nets.run_montecarlo`` for
that batch only; the worker loads the dataset itself (same path and split settings) and writes its
batch file atomically into the output directory, so that directory and the dataset must be on a
filesystem shared with the workers.  Network i's initialisation and batch order depend only on i
and the seeds, so the results do not depend on the cluster.

Without a scheduler nothing here is used: generation runs on local processes.
"""

from __future__ import annotations

import os

from nets import Splits, run_montecarlo

from .._version import __version__
from ..data import check_version as _check_version
from ..data import chunk_task, connect, load_network_data, run_chunks_dask

__all__ = ["connect", "chunk_task", "run_chunks_dask", "montecarlo_dask"]

# ---------------------------------------------------------------------------------------------
# Monte Carlo
# ---------------------------------------------------------------------------------------------
_SPLITS: dict = {}


def _mc_splits(data_args: dict):
    key = tuple(sorted(data_args.items()))
    if key not in _SPLITS:
        _SPLITS.clear()
        _SPLITS[key] = Splits.from_data(load_network_data(data_args["path"],
                                                          test_fraction=data_args["test_fraction"],
                                                          val_fraction=data_args["val_fraction"],
                                                          max_rows=data_args["max_rows"]))
    return _SPLITS[key]


def _mc_task(version: str, data_args: dict, out_dir: str, mlp, tc, pc, mc, data_info: dict,
             batch: int) -> str:
    import io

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
