"""Scale-out on a Dask distributed cluster: the Monte Carlo backend (one task per batch of networks,
``nets.run_montecarlo(batches=[b])`` on the workers) and, re-exported from :mod:`moth_ocp.data`,
the dataset chunk backend.  Needs ``pip install 'moth-ocp[dask]'`` when used."""

from ._dask import chunk_task, connect, montecarlo_dask, run_chunks_dask

__all__ = ["chunk_task", "connect", "montecarlo_dask", "run_chunks_dask"]
