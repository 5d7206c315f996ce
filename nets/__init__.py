"""nets: JAX (and PyTorch) networks that learn the moth's inverse map, pruning and Monte Carlo.

Main entry points: :class:`MLPConfig`, :class:`TrainConfig`, :class:`PruneConfig`,
:class:`MonteCarloConfig`; :func:`init_stacked` (P networks), :func:`train_phase`,
:func:`run_sequence` (dense training then prune-and-retrain), :func:`run_montecarlo`,
:func:`analyze`; :class:`Protocol` / ``PROTOCOLS`` (``"paper"``: the authors' procedure,
``"improved"``: the project's recipe); :func:`load_predictors` (physical in, physical out).
The PyTorch backend is ``nets.torch_backend`` (imported on demand; needs torch).
"""

from ._analysis import (
    PAPER,
    PAPER_RELATIVE_THRESHOLD,
    analyze,
    format_report,
    input_connections,
    layer_table,
    optimal_counts,
    optimal_levels,
)
from ._io import (
    RunData,
    RunWriter,
    load_networks,
    mlp_from_meta,
    read_level,
    read_run,
    run_sequence_to_file,
    save_networks,
)
from ._mlp import (
    MLPConfig,
    MLPParams,
    apply,
    apply_stacked,
    init_params,
    init_stacked,
    mse,
    network_keys,
    ones_masks,
)
from ._montecarlo import MonteCarloConfig, run_montecarlo
from ._predict import PAPER_INPUT_NAMES, PAPER_OUTPUT_NAMES, Predictor, load_predictors, scalers_from
from ._progress import Progress, progress_bar, step_budget
from ._protocol import IMPROVED_NOTES, PROTOCOLS, Protocol, get_protocol
from ._prune import DEFAULT_SCHEDULE, PruneConfig, apply_masks, magnitude_masks, mask_counts, prune_count
from ._sequence import SequenceResult, Splits, run_sequence, train_dense, train_eval_rows
from ._sequence import _eval_all as eval_all
from ._train import (
    PhaseLog,
    TrainConfig,
    TrainState,
    check_xy,
    evaluate,
    init_state,
    lr_factor,
    restart,
    train_phase,
)

__all__ = [
    "DEFAULT_SCHEDULE",
    "PAPER",
    "PAPER_RELATIVE_THRESHOLD",
    "MLPConfig",
    "Progress",
    "progress_bar",
    "step_budget",
    "MLPParams",
    "MonteCarloConfig",
    "PAPER_INPUT_NAMES",
    "PAPER_OUTPUT_NAMES",
    "PROTOCOLS",
    "PhaseLog",
    "Predictor",
    "Protocol",
    "PruneConfig",
    "RunData",
    "RunWriter",
    "SequenceResult",
    "Splits",
    "TrainConfig",
    "TrainState",
    "analyze",
    "apply",
    "apply_masks",
    "apply_stacked",
    "check_xy",
    "eval_all",
    "evaluate",
    "format_report",
    "get_protocol",
    "IMPROVED_NOTES",
    "load_predictors",
    "scalers_from",
    "init_params",
    "init_stacked",
    "init_state",
    "input_connections",
    "layer_table",
    "load_networks",
    "magnitude_masks",
    "mlp_from_meta",
    "mask_counts",
    "mse",
    "network_keys",
    "ones_masks",
    "optimal_counts",
    "optimal_levels",
    "prune_count",
    "read_level",
    "read_run",
    "restart",
    "run_montecarlo",
    "run_sequence",
    "run_sequence_to_file",
    "save_networks",
    "train_dense",
    "train_eval_rows",
    "lr_factor",
    "train_phase",
]
