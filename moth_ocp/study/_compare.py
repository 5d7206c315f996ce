"""Network versus optimizer: the metrics (small pure functions) and the comparison driver.

Units: controls F [g cm/s^2], alpha [rad], tau [g cm^2/s^2]; force vector Fx, Fy [g cm/s^2];
positions x, y [cm], angles theta, phi [rad]; velocities cm/s and rad/s; times in s.  Network
outputs are in OUTPUT_NAMES order (Fx, Fy, tau, xdot_f, ydot_f, phidot_f, thetadot_f).

:func:`compare` evaluates networks of a pruning run (``moth-ocp prune`` / ``montecarlo`` output) on
the held-out test split of the dataset they were trained on and returns a JSON-ready dict; the
benchmark ``benchmarks/network_vs_optimizer.py`` and ``moth-ocp demo`` call it.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ..data import controls_from_outputs, network_inputs, network_outputs
from ..ocp import fast_target_residual_tol

if TYPE_CHECKING:  # nets (and jax) load only when a comparison runs
    from nets import MLPConfig, MLPParams, Predictor
    from nets.torch_backend import TorchMLP
from ._metrics import (
    POS_IDX,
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

__all__ = [
    "stats",
    "wrap_angle",
    "scaled_mse",
    "output_errors",
    "control_errors",
    "final_position_errors",
    "velocity_errors",
    "tracking_rms",
    "speedup",
    "time_call",
    "warm_start_summary",
    "CompareConfig",
    "compare",
]

@dataclass(frozen=True)
class CompareConfig:
    """What :func:`compare` measures.

    levels: prune levels (indices into the run's sparsity) to evaluate; None = all.
    network: row (within the run file) of the network the per-level study uses.
    n_physical: test rows re-simulated with the reference integrator per network.
    n_optimizer: test rows solved by the optimizer (cold and warm), a prefix of the physical rows.
    batch_sizes: batch sizes of the latency study (the largest one is the "batched" figure).
    latency_level: level whose pruned network is timed (None: the most pruned level whose test
        loss is <= threshold, else the dense one).
    threshold: the paper's 1e-3 on the scaled loss.
    min_time: seconds spent per timing.
    threads: threads of the sparse kernel (None: all cores).
    workers: processes/threads of the simulator and optimizer.
    residual_tol: the optimizer's success threshold on the final position (cm / rad); the fast
        integrator's targets are only exact to a few 1e-6 (default
        :func:`moth_ocp.ocp.fast_target_residual_tol`, 3e-6).
    """

    levels: tuple[int, ...] | None = None
    network: int = 0
    n_physical: int = 200
    n_optimizer: int = 20
    batch_sizes: tuple[int, ...] = (1, 128, 10_000, 1_000_000)
    latency_level: int | None = None
    threshold: float = 1e-3
    min_time: float = 0.3
    threads: int | None = None
    workers: int | None = None
    residual_tol: float = fast_target_residual_tol()
    montecarlo: str | None = None  # directory with batch_*.h5 for the optimally sparse networks
    n_montecarlo: int = 20  # at most this many optimally sparse networks evaluated

    def __post_init__(self) -> None:
        for name in ("network", "n_physical", "n_optimizer", "n_montecarlo"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise ValueError(f"CompareConfig.{name} must be an integer >= 0, got {v!r}")
        if self.n_optimizer > self.n_physical:
            raise ValueError(
                f"CompareConfig.n_optimizer ({self.n_optimizer}) must not exceed n_physical "
                f"({self.n_physical})"
            )
        bs = tuple(int(b) for b in self.batch_sizes)
        if not bs or any(b < 1 for b in bs):
            raise ValueError(f"CompareConfig.batch_sizes must be positive integers, got {self.batch_sizes!r}")
        object.__setattr__(self, "batch_sizes", bs)
        for name in ("threshold", "min_time", "residual_tol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"CompareConfig.{name} must be a positive number, got {v!r}")
        if self.levels is not None:
            object.__setattr__(self, "levels", tuple(int(v) for v in self.levels))


@dataclass
class _Net:
    params: MLPParams
    masks: MLPParams
    mlp: MLPConfig
    label: str
    sparsity: float
    extra: dict = field(default_factory=dict)


def _predict_jax(net: _Net, X):
    import jax.numpy as jnp

    from nets import apply

    p = type(net.params)(
        tuple(jnp.asarray(w[0]) for w in net.params.weights),
        tuple(jnp.asarray(b[0]) for b in net.params.biases),
    )
    m = type(net.masks)(
        tuple(jnp.asarray(w[0]) for w in net.masks.weights),
        tuple(jnp.asarray(b[0]) for b in net.masks.biases),
    )
    return np.asarray(apply(p, jnp.asarray(X, jnp.float32), net.mlp.activation, m), np.float64)


def _predictor(net: _Net, data) -> Predictor:
    """The network (row 0 of its stacked arrays) as the public :class:`nets.Predictor` (physical in,
    physical out) with the scalers of the training split it was trained on."""
    from nets import MLPParams, Predictor, scalers_from

    def row(p):
        return MLPParams(tuple(np.asarray(w[0]) for w in p.weights),
                         tuple(np.asarray(b[0]) for b in p.biases))

    return Predictor(row(net.params), row(net.masks), net.mlp.activation,
                     scalers_from(data.x_scaler, data.y_scaler), data.input_names, data.output_names)


def _accuracy(net: _Net, data, raw, io, phys_rows, log) -> dict:
    """Control and physical errors of one network on the test split: ``raw`` (x0, u, xf) and ``io``
    (its physical network inputs (n, 10) and outputs (n, 7)) through its :class:`nets.Predictor`."""
    from ..integrate import simulate

    x0, u, xf = raw
    Xt, Yt = io
    pred = _predictor(net, data)
    Yp = pred.predict(Xt)
    Ys = pred.scale_outputs(Yp)
    up = controls_from_outputs(Yp)
    out = {
        "label": net.label,
        "sparsity": net.sparsity,
        **net.extra,
        "n_test": int(len(Ys)),
        "scaled_mse": scaled_mse(Ys, pred.scale_outputs(Yt)),
        "output_errors": output_errors(Yp, Yt),
        "control_errors": control_errors(up, u),
    }
    k = phys_rows
    if k > 0:
        t0 = time.perf_counter()
        sim = simulate(x0[:k], up[:k], method="reference")
        target = xf[:k][:, list(POS_IDX)]
        ok = sim.ok
        out["physical"] = {
            "n": int(k),
            "failed": int((~ok).sum()),
            "final_position_error": final_position_errors(sim.xf[ok], target[ok]),
            "velocity_error": velocity_errors(Yp[:k][ok], sim.xf[ok]),
            "seconds": time.perf_counter() - t0,
        }
    log(f"  {net.label}: test loss {out['scaled_mse']['loss']:.3e}")
    return out


def _latency(net: _Net, dense: _Net, data, cfg: CompareConfig, t_opt: float | None, log,
             t_opt_alone: float | None = None) -> dict:
    """Single-query and batched timings of JAX (dense, masked), torch and the sparse C kernels.
    t_opt: the optimizer's mean time per problem within its batch (s); t_opt_alone: its median time
    for one problem solved alone (s), the latency a single query replaces."""
    import jax
    import jax.numpy as jnp

    from nets import apply

    from ..inference import SparseConfig, SparseNetwork, layers_from_params

    rng = np.random.default_rng(0)
    nmax = max(cfg.batch_sizes)
    Xs = data.X_test[rng.integers(0, len(data.X_test), nmax)].astype(np.float32)
    out: dict = {
        "level_label": net.label,
        "sparsity": net.sparsity,
        "batch_sizes": list(cfg.batch_sizes),
        "rows": {},
    }

    def one(p):
        return type(p)(
            tuple(jnp.asarray(w[0]) for w in p.weights), tuple(jnp.asarray(b[0]) for b in p.biases)
        )

    act = net.mlp.activation
    pd, pp, mp = one(dense.params), one(net.params), one(net.masks)
    f_dense = jax.jit(lambda x: apply(pd, x, act))
    f_mask = jax.jit(lambda x: apply(pp, x, act, mp))
    ws, bs = layers_from_params(net.params, net.masks, 0)
    wd, bd = layers_from_params(dense.params, dense.masks, 0)
    sp = {
        dt: SparseNetwork(ws, bs, act, config=SparseConfig(dtype=dt, threads=cfg.threads, lanes=lanes))
        for dt, lanes in (("float64", 16), ("float32", 64))
    }
    dn = SparseNetwork(wd, bd, act, config=SparseConfig(dtype="float64", threads=cfg.threads, compact=False))
    out["weights"] = {
        "dense": dn.n_dense,
        "pruned_nonzero": sp["float64"].nnz_pruned,
        "after_compaction": sp["float64"].nnz,
        "hidden_widths_after_compaction": sp["float64"].info["hidden_widths"],
        "reduction": dn.n_dense / max(1, sp["float64"].nnz),
    }
    f_sx = sp["float64"].sx_function()
    out["weights"]["sx_instructions"] = int(f_sx.n_instructions())
    ref = _predict_jax(net, Xs[:1000])
    agree = {
        "sparse_float64": float(np.abs(sp["float64"].predict(Xs[:1000]) - ref).max()),
        "sparse_float32": float(np.abs(sp["float32"].predict(Xs[:1000]) - ref).max()),
    }
    tm_d: TorchMLP | None
    tm_p: TorchMLP | None
    try:
        import torch

        from nets.torch_backend import from_jax

        torch.set_grad_enabled(False)
        tm_d = from_jax(dense.params, None, dense.mlp, index=0).eval()
        tm_p = from_jax(net.params, net.masks, net.mlp, index=0).eval()
        agree["torch_masked"] = float(np.abs(tm_p(torch.as_tensor(Xs[:1000])).numpy() - ref).max())
    except ImportError:
        tm_d = tm_p = None
    single: dict = {}
    X1 = Xs[:1]
    single["jax_dense_python_call"] = time_call(lambda: np.asarray(f_dense(X1)), min_time=cfg.min_time)
    single["jax_masked_python_call"] = time_call(lambda: np.asarray(f_mask(X1)), min_time=cfg.min_time)
    if tm_d is not None and tm_p is not None:
        import torch

        t1 = torch.as_tensor(X1)
        single["torch_dense_python_call"] = time_call(lambda: tm_d(t1), min_time=cfg.min_time)
        single["torch_masked_python_call"] = time_call(lambda: tm_p(t1), min_time=cfg.min_time)
    x1 = np.asarray(X1[0], np.float64)
    single["sparse_python_call"] = time_call(lambda: sp["float64"].predict_one(x1), min_time=cfg.min_time)
    fast_one = sp["float64"].predict_fast_one()  # the blocked kernel's one-call single query
    single["sparse_fast_python_call"] = time_call(lambda: fast_one(x1), min_time=cfg.min_time)
    nser = 2000
    Xser = np.asarray(Xs[:nser], np.float64)
    for path in ("c", "csr", "sx"):
        t0 = time.perf_counter()
        Yser = sp["float64"].predict_serial(Xser[:10], path=path)  # compiles on first use
        comp = time.perf_counter() - t0
        r = time_call(lambda path=path: sp["float64"].predict_serial(Xser, path=path), min_time=cfg.min_time)
        single[f"sparse_{path}_in_c"] = {"per_query_s": r["best_s"] / nser, "compile_or_first_call_s": comp}
        agree[f"sparse_{path}_single"] = float(np.abs(Yser - ref[:10]).max())
    r = time_call(lambda: dn.predict_serial(Xser, path="csr"), min_time=cfg.min_time)
    single["dense_csr_in_c"] = {"per_query_s": r["best_s"] / nser}
    out["single_query"] = single
    out["agreement_max_abs_scaled"] = agree
    rows = out["rows"]
    for n in cfg.batch_sizes:
        Xb = Xs[:n]
        Xb64 = np.asarray(Xb, np.float64)
        row = {}
        mt = cfg.min_time if n < 100_000 else 0.0
        row["jax_dense"] = time_call(lambda Xb=Xb: f_dense(Xb).block_until_ready(), min_time=mt)
        row["jax_masked"] = time_call(lambda Xb=Xb: f_mask(Xb).block_until_ready(), min_time=mt)
        if tm_d is not None and tm_p is not None:
            import torch

            tb = torch.as_tensor(Xb)
            row["torch_dense"] = time_call(lambda tb=tb: tm_d(tb), min_time=mt)
            row["torch_masked"] = time_call(lambda tb=tb: tm_p(tb), min_time=mt)
        row["sparse_blocked_float64"] = time_call(lambda Xb64=Xb64: sp["float64"].predict(Xb64), min_time=mt)
        row["sparse_blocked_float32"] = time_call(lambda Xb=Xb: sp["float32"].predict(Xb), min_time=mt)
        if n <= 100_000:
            row["dense_blocked_float64"] = time_call(lambda Xb64=Xb64: dn.predict(Xb64), min_time=mt)
        for v in row.values():
            v["queries_per_s"] = n / v["best_s"]
            v["per_query_s"] = v["best_s"] / n
        rows[str(n)] = row
        log(f"  batch {n}: " + ", ".join(f"{k} {v['queries_per_s']:.3g}/s" for k, v in row.items()))
    big = rows[str(nmax)]
    best_sparse_q = max(
        big["sparse_blocked_float64"]["queries_per_s"], big["sparse_blocked_float32"]["queries_per_s"]
    )
    best_single = min(single[f"sparse_{p}_in_c"]["per_query_s"] for p in ("c", "csr", "sx"))
    ref_rows = rows[str(max(b for b in cfg.batch_sizes if b <= 100_000))]
    out["summary"] = {
        "sparse_single_query_s": best_single,
        "sparse_batched_queries_per_s": best_sparse_q,
        "sparse_over_dense_same_kernel_batched": speedup(
            ref_rows["dense_blocked_float64"]["best_s"], ref_rows["sparse_blocked_float64"]["best_s"]
        ),
        "sparse_over_dense_same_kernel_single": speedup(
            single["dense_csr_in_c"]["per_query_s"], single["sparse_csr_in_c"]["per_query_s"]
        ),
        "sparse_over_jax_dense_batched": speedup(big["jax_dense"]["best_s"], 1.0 / best_sparse_q * nmax),
        "weight_reduction": out["weights"]["reduction"],
        "targets": {"single_query_s": 2e-6, "batched_queries_per_s": 1e7, "speedup_vs_optimizer": 1000.0},
    }
    if t_opt is not None:
        out["summary"]["optimizer_solve_time_mean_s"] = t_opt
        out["summary"]["speedup_single_query_vs_optimizer"] = speedup(t_opt, best_single)
        out["summary"]["speedup_batched_vs_optimizer"] = speedup(t_opt, 1.0 / best_sparse_q)
    if t_opt_alone is not None:
        out["summary"]["optimizer_one_problem_alone_median_s"] = t_opt_alone
        out["summary"]["speedup_single_query_vs_optimizer_alone"] = speedup(t_opt_alone, best_single)
    return out


def _load_networks(run_path, cfg: CompareConfig):
    from nets import mlp_from_meta, read_level, read_run

    r = read_run(run_path)
    meta = r.meta
    mlp = mlp_from_meta(meta["config"])
    L = len(r.sparsity)
    levels = range(L) if cfg.levels is None else cfg.levels
    nets = []
    row = cfg.network
    if not 0 <= row < len(r.network_id):
        raise ValueError(f"CompareConfig.network: row {row} not in the run ({len(r.network_id)} networks)")
    for lv in levels:
        if not 0 <= lv < L:
            raise ValueError(f"CompareConfig.levels: level {lv} not in 0 .. {L - 1}")
        p, m = read_level(run_path, lv, [row])
        nets.append(
            _Net(
                p,
                m,
                mlp,
                f"level {lv} ({r.sparsity[lv]:.2f})",
                float(r.sparsity[lv]),
                {
                    "level": int(lv),
                    "network_id": int(r.network_id[row]),
                    "test_loss_run": float(r.test_loss[row, lv]),
                },
            )
        )
    return r, mlp, nets


def compare(
    dataset,
    run_path: str | os.PathLike[str],
    cfg: CompareConfig | None = None,
    *,
    command: str | None = None,
    predictions_path=None,
    log=None,
) -> dict:
    """Network-versus-optimizer comparison (JSON-ready dict).

    dataset: the HDF5 dataset the networks were trained on; its test split (the same fractions and
    rows as the run's metadata) is used.  run_path: a run file (one network row is studied through
    all levels).  command: the command line recorded in the result.  predictions_path: optional
    .npz written with the test outputs (physical) of the dense and the chosen network and example
    20 ms trajectories (generating vs network controls) for the report's figures.
    """
    from ..data import load_network_data
    from ..ocp import InverseSettings, solve_inverse

    cfg = CompareConfig() if cfg is None else cfg
    log = log or (lambda s: print(s, file=sys.stderr))
    t_all = time.perf_counter()
    run, mlp, nets = _load_networks(run_path, cfg)
    dmeta = run.meta.get("data", {})
    data = load_network_data(
        dataset,
        test_fraction=dmeta.get("test_fraction", 0.1),
        val_fraction=dmeta.get("val_fraction", 0.2),
        max_rows=dmeta.get("max_rows"),
    )
    raw = data.raw("test")
    io = (network_inputs(raw[0], raw[2]), network_outputs(raw[1], raw[2]))  # physical, test rows
    nphys = min(cfg.n_physical, len(raw[0]))
    nopt = min(cfg.n_optimizer, nphys)
    res: dict = {
        "format": "moth_ocp.compare",
        "version": 1,
        "command": command or " ".join(sys.argv),
        "dataset": str(dataset),
        "run": str(run_path),
        "config": asdict(cfg),
        "mlp": asdict(mlp),
        "sparsity": run.sparsity.tolist(),
        "n_test": int(len(raw[0])),
    }
    # sanity: the generating controls reproduce the targets with the reference integrator
    from ..integrate import simulate

    if nphys:
        sim = simulate(raw[0][:nphys], raw[1][:nphys], method="reference")
        res["generating_controls_physical"] = final_position_errors(sim.xf, raw[2][:nphys][:, list(POS_IDX)])
    log(f"accuracy of {len(nets)} level(s) on {len(raw[0])} test rows ({nphys} re-simulated)")
    res["levels"] = [_accuracy(n, data, raw, io, nphys, log) for n in nets]
    if cfg.montecarlo:
        res["montecarlo"] = _montecarlo_optimal(cfg, data, raw, io, nphys, log)
    # the optimizer on the same problems, cold and warm-started from the chosen network
    losses = [lv["scaled_mse"]["loss"] for lv in res["levels"]]
    if cfg.latency_level is not None:
        pick = [i for i, n in enumerate(nets) if n.extra["level"] == cfg.latency_level]
        if not pick:
            raise ValueError(
                f"CompareConfig.latency_level {cfg.latency_level} is not among the evaluated levels"
            )
        li = pick[0]
    else:
        under = [i for i, v in enumerate(losses) if v <= cfg.threshold]
        li = max(under, key=lambda i: nets[i].sparsity) if under else int(np.argmin(losses))
    chosen = nets[li]
    dense = min(nets, key=lambda n: n.sparsity)
    res["chosen_level"] = {
        "index": li,
        "level": chosen.extra["level"],
        "sparsity": chosen.sparsity,
        "rule": "most pruned level with test loss <= threshold (else the best)"
        if cfg.latency_level is None
        else "CompareConfig.latency_level",
    }
    t_opt = t_opt_alone = None
    if nopt:
        x0, u, xf = (a[:nopt] for a in raw)
        target = xf[:, list(POS_IDX)]
        st = InverseSettings(residual_tol=cfg.residual_tol)
        log(f"optimizer: {nopt} problems, cold start")
        cold = solve_inverse(x0, target, settings=st, workers=cfg.workers)
        u_net = controls_from_outputs(_predictor(chosen, data).predict(io[0][:nopt]))
        log(f"optimizer: {nopt} problems, warm start from {chosen.label}")
        warm = solve_inverse(x0, target, settings=st, initial_guess=u_net, workers=cfg.workers)
        # the same problems one at a time: what one query costs the optimizer (its batch shares
        # the work across SIMD lanes and workers)
        alone = []
        for i in range(nopt):
            t1 = time.perf_counter()
            solve_inverse(x0[i], target[i], settings=st, workers=1)
            alone.append(time.perf_counter() - t1)
        res["optimizer"] = {
            "n": int(nopt),
            "residual_tol": cfg.residual_tol,
            "residual": stats(cold.residual),
            "success_rate": float(np.mean(cold.success)),
            "solve_time": stats(cold.solve_time),
            "solve_time_one_problem_alone": stats(np.asarray(alone)),
            "outcomes": {o: int(np.sum(cold.outcome == o)) for o in sorted(set(cold.outcome.tolist()))},
            "control_errors_vs_generating": control_errors(cold.controls, u),
            "warm_start": warm_start_summary(cold, warm),
        }
        # the chosen network's own physical residual on exactly these problems
        sim = simulate(x0, u_net, method="reference")
        d = sim.xf[:, list(POS_IDX)] - target
        d[:, 2:] = wrap_angle(d[:, 2:])
        res["optimizer"]["network_residual_same_problems"] = stats(np.max(np.abs(d), axis=1))
        t_opt = float(np.mean(cold.solve_time))
        t_opt_alone = float(np.median(alone))
    if predictions_path is not None:
        Xt, Yt = io
        Yd = _predictor(dense, data).predict(Xt)
        Yc = _predictor(chosen, data).predict(Xt)
        k = min(6, len(raw[0]))
        tt = np.linspace(0.0, 0.02, 41)
        tr_true = simulate(raw[0][:k], raw[1][:k], method="reference", t_eval=tt).xs
        tr_net = simulate(raw[0][:k], controls_from_outputs(Yc[:k]), method="reference", t_eval=tt).xs
        assert tr_true is not None and tr_net is not None  # t_eval given: trajectories are kept
        np.savez_compressed(
            predictions_path,
            y_true=Yt,
            y_dense=Yd,
            y_chosen=Yc,
            traj_t=tt,
            traj_true=tr_true,
            traj_net=tr_net,
            u_true=raw[1][:k],
            u_net=controls_from_outputs(Yc[:k]),
            chosen_sparsity=np.array(chosen.sparsity),
            dense_sparsity=np.array(dense.sparsity),
        )
        res["predictions_file"] = str(predictions_path)
    log(f"latency of {chosen.label} against the dense network")
    res["latency"] = _latency(chosen, dense, data, cfg, t_opt, log, t_opt_alone)
    res["seconds"] = time.perf_counter() - t_all
    return res


def _montecarlo_optimal(cfg: CompareConfig, data, raw, io, nphys: int, log) -> dict:
    """Accuracy of the Monte Carlo's optimally sparse networks (each at its own optimal level)."""
    from pathlib import Path

    from nets import mlp_from_meta, optimal_levels, read_level, read_run

    assert cfg.montecarlo is not None  # the caller runs this only with a Monte Carlo directory
    files = sorted(Path(cfg.montecarlo).glob("batch_*.h5"))
    if not files:
        raise FileNotFoundError(f"{cfg.montecarlo}: no batch_*.h5 run files")
    out: list[dict] = []
    for f in files:
        r = read_run(f)
        mlp = mlp_from_meta(r.meta["config"])
        lv = optimal_levels(r.val_loss, cfg.threshold)
        for row in np.flatnonzero(lv >= 0):
            if len(out) >= cfg.n_montecarlo:
                break
            p, m = read_level(f, int(lv[row]), [int(row)])
            net = _Net(
                p,
                m,
                mlp,
                f"net {int(r.network_id[row])} @ {r.sparsity[lv[row]]:.2f}",
                float(r.sparsity[lv[row]]),
                {"network_id": int(r.network_id[row]), "level": int(lv[row])},
            )
            a = _accuracy(net, data, raw, io, min(nphys, 50), log)
            out.append(a)
    return {"threshold": cfg.threshold, "split": "val", "networks": out}


def sparse_predictor(run_path: str | os.PathLike[str], level: int, row: int = 0, config=None):
    """The compiled sparse network of one run level as a physical predictor.

    Returns (predict: (n, 10) physical inputs -> (n, 7) physical outputs, (lo, hi) of the training
    inputs (10,), label).  The scalers are those stored in the run's metadata.
    """
    from nets import mlp_from_meta, read_level, read_run

    from ..inference import SparseNetwork, layers_from_params, scalers_from_meta

    r = read_run(run_path)
    meta = r.meta
    mlp = mlp_from_meta(meta["config"])
    d = meta.get("data", {})
    if "x_scaler" not in d or "y_scaler" not in d:
        raise ValueError(f"{run_path}: the run metadata holds no scalers")
    xs, ys = scalers_from_meta(d)
    p, m = read_level(run_path, level, [row])
    ws, bs = layers_from_params(p, m, 0)
    net = SparseNetwork(ws, bs, mlp.activation, x_scaler=xs, y_scaler=ys, config=config)
    label = (
        f"network {int(r.network_id[row])} at sparsity {r.sparsity[level]:.2f} "
        f"(sparse C kernel, {net.nnz} weights)"
    )
    return net.predict, (xs.lo, xs.hi), label
