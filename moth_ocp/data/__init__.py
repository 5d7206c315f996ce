"""Datasets of sampled trajectories and the networks' view of them.

``_spec.py`` (what a dataset is: format constants, :class:`DatasetSpec`, seeded sampling),
``_worker.py`` (the work of one chunk), ``_journal.py`` (resumable journal and its lock),
``_generate.py`` (:func:`generate_dataset`: orchestration and HDF5 assembly), ``_cluster.py``
(the same chunks on a Dask cluster), ``_hdf5.py`` (:func:`open_dataset`, :func:`validate_dataset`),
``_features.py`` (network inputs/outputs, :class:`MinMaxScaler`) and ``_network.py``
(:func:`load_network_data`, scaler files).  :class:`NetworkData` carries the six arrays that
``nets.Splits.from_data`` accepts.

Semi-public, for :mod:`moth_ocp.distributed`, the service and tests: ``chunk_task``, ``connect``,
``run_chunks_dask``, ``check_version``, ``output_matches``, ``take_rows``, ``finished_chunks`` (a
job's journal, read by name) and the module objects
``generation`` and ``journal`` (tests interrupt a job by patching their functions).
"""

from . import _generate as generation
from . import _journal as journal
from ._cluster import check_version, chunk_task, connect, run_chunks_dask
from ._convention import add_dimensions, attach, file_identity, refuse_overwrite, write_array, write_header
from ._features import (
    INPUT_NAMES,
    INPUT_UNITS,
    OUTPUT_NAMES,
    OUTPUT_UNITS,
    MinMaxScaler,
    controls_from_outputs,
    network_inputs,
    network_outputs,
)
from ._generate import GenerateResult, _output_matches, generate_dataset
from ._hdf5 import Dataset, ValidationReport, _take_rows, open_dataset, validate_dataset
from ._journal import finished_chunks
from ._network import SPLITS, NetworkData, load_network_data, load_scalers, save_scalers
from ._spec import (
    DEFAULT_CHUNK_SIZE,
    FILE_BYTES_PER_ROW,
    FORMAT,
    FORMAT_VERSION,
    H5_CHUNK_ROWS,
    JOURNAL_BYTES_PER_ROW,
    JOURNAL_SUFFIX,
    MAX_ROWS,
    SAMPLING_BLOCK,
    DatasetSpec,
    sample_inputs,
)

output_matches = _output_matches
take_rows = _take_rows

__all__ = ["DEFAULT_CHUNK_SIZE", "FILE_BYTES_PER_ROW", "JOURNAL_BYTES_PER_ROW", "MAX_ROWS",
           "FORMAT", "FORMAT_VERSION", "H5_CHUNK_ROWS", "INPUT_NAMES", "INPUT_UNITS",
           "JOURNAL_SUFFIX", "OUTPUT_NAMES", "OUTPUT_UNITS", "SAMPLING_BLOCK", "SPLITS", "Dataset",
           "DatasetSpec", "GenerateResult", "MinMaxScaler", "NetworkData", "ValidationReport",
           "check_version", "chunk_task", "connect", "controls_from_outputs", "finished_chunks",
           "generate_dataset",
           "generation", "journal", "load_network_data", "load_scalers", "network_inputs",
           "network_outputs", "open_dataset", "output_matches", "run_chunks_dask", "sample_inputs",
           "save_scalers", "take_rows", "validate_dataset", "add_dimensions", "attach", "file_identity",
           "refuse_overwrite", "write_array", "write_header"]
