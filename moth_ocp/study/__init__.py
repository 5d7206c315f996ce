"""Studies on top of the library: the metrics (``_metrics.py``), the network-versus-optimizer
comparison with its latency measurements (``_compare.py``), the closed-loop study with network
controllers (``_closed_loop.py``) and the report (``_report.py``).

Semi-public (for the benchmarks): ``Net`` (one network of a run, as the comparison holds it) and
``latency`` (the latency section of :func:`compare`).
"""

from ._closed_loop import ClosedLoopConfig, NetworkController, out_of_range, run_closed_loop_study
from ._compare import CompareConfig, _latency, _Net, compare, sparse_predictor
from ._metrics import (
    control_errors,
    final_position_errors,
    output_errors,
    scaled_mse,
    speedup,
    stats,
    time_call,
    tracking_rms,
    velocity_errors,
    warm_start_summary,
    wrap_angle,
)
from ._report import PAPER_NUMBERS, build_report

Net = _Net
latency = _latency

__all__ = ["PAPER_NUMBERS", "ClosedLoopConfig", "CompareConfig", "Net", "NetworkController", "build_report",
           "compare", "control_errors", "final_position_errors", "latency", "out_of_range", "output_errors",
           "run_closed_loop_study", "scaled_mse", "sparse_predictor", "speedup", "stats", "time_call",
           "tracking_rms", "velocity_errors", "warm_start_summary", "wrap_angle"]
