"""Benchmark of issue 3: inverse-control solves and flower-tracking MPC vs the sampling baseline.

    .venv/bin/python -m benchmarks.inverse_mpc [--n 200] [--strokes 500] [--samples 2500]
        [--dataset D.h5 --n-dataset 5000 --n-single 1000]

With ``--dataset`` (e.g. ``moth-ocp generate --n 20000 --seed 77 --out D.h5``): dataset targets
at the residual_tol of ``moth-ocp inverse`` (6 x the dataset's rtol for the fast method:
``moth_ocp.ocp.fast_target_residual_tol``), the forward integrator on the same rows in the same
run, the batch (wall
throughput, fallback count, amortised percentiles) and one problem at a time (p50 ... p99.9).
Sections not measured in a run are kept from the existing JSON.

Inverse problems are generated here: states and controls drawn from Table S3 (SamplingRanges),
final states by simulate(method="reference"); the residual is re-measured with the reference.
Prints p50/p90/p99 solve time, success rate and control error; then runs the flower task with the
Ipopt MPC and the sampler and prints RMS tracking error (y, x, theta) and compute time per stroke.
JSON goes to benchmarks/results/inverse_mpc.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import numpy as np

from moth_ocp import mpc
from moth_ocp.integrate import simulate
from moth_ocp.model import POSITION_INDEX, SamplingRanges
from moth_ocp.ocp import solve_inverse


def inverse_problems(n: int, seed: int):
    rng = np.random.default_rng(seed)
    r = SamplingRanges()
    lo, hi = (np.array(b) for b in r.state_bounds())
    x0 = lo + (hi - lo) * rng.random((n, 8))
    clo, chi = (np.array(b) for b in r.control_bounds())
    u = clo + (chi - clo) * rng.random((n, 3))
    sim = simulate(x0, u, method="reference")
    ok = sim.ok
    return x0[ok], u[ok], sim.xf[ok]


def bench_inverse(n: int, seed: int, workers: int) -> dict:
    x0, u, xf = inverse_problems(n, seed)
    t0 = time.perf_counter()
    res = solve_inverse(x0, xf[:, list(POSITION_INDEX)], workers=workers, verify=True)
    wall = time.perf_counter() - t0
    rng_ = np.array([44300.0, 2 * math.pi, 2e5])
    d = (res.controls - u) / rng_
    d[:, 1] = ((res.controls[:, 1] - u[:, 1] + math.pi) % (2 * math.pi) - math.pi) / (2 * math.pi)
    err = np.abs(d).max(axis=1)
    uniq = res.unique
    t = res.solve_time
    out = {"n": int(len(x0)), "workers": workers, "wall_s": wall,
           "solve_time_ms": {"p50": float(np.median(t) * 1e3), "p90": float(np.percentile(t, 90) * 1e3),
                             "p99": float(np.percentile(t, 99) * 1e3), "max": float(t.max() * 1e3)},
           "success_rate": float(res.success.mean()), "unique_rate": float(uniq.mean()),
           "iterations_median": float(np.median(res.iterations)),
           "control_error_rel_max_unique": float(err[uniq].max()) if uniq.any() else None,
           "control_error_rel_p99_unique": float(np.percentile(err[uniq], 99)) if uniq.any() else None,
           "within_1e-6_unique": float(np.mean(err[uniq] < 1e-6)) if uniq.any() else None,
           "residual_reference_max": float(res.residual.max()),
           "residual_reference_p99": float(np.percentile(res.residual, 99)),
           "statuses": {s: int(np.sum(res.status == s)) for s in set(res.status)}}
    # latency: the same problems solved one at a time (what a single query costs)
    single = []
    for i in range(min(len(x0), 100)):
        t1 = time.perf_counter()
        solve_inverse(x0[i], xf[i, list(POSITION_INDEX)], workers=1)
        single.append(time.perf_counter() - t1)
    single = np.array(single)
    out["single_problem_ms"] = {"n": int(single.size), "p50": float(np.median(single) * 1e3),
                                "p90": float(np.percentile(single, 90) * 1e3),
                                "p99": float(np.percentile(single, 99) * 1e3)}
    out["solved_by_shooting"] = int(res.info.get("solved_by_shooting", 0))
    sp = out["single_problem_ms"]
    print(f"inverse, one problem at a time: p50 {sp['p50']:.2f} ms  p90 {sp['p90']:.2f} ms  "
          f"p99 {sp['p99']:.2f} ms  (shooting solved {out['solved_by_shooting']} of {out['n']})")
    tm = out["solve_time_ms"]
    print(f"inverse: n={out['n']}  p50 {tm['p50']:.1f} ms  p90 {tm['p90']:.1f}"
          f"  p99 {tm['p99']:.1f} ms  success {out['success_rate']:.2%}  unique "
          f"{out['unique_rate']:.2%}  control err max {out['control_error_rel_max_unique']:.2e}  "
          f"residual(ref) max {out['residual_reference_max']:.2e}")
    return out


def _pct(t: np.ndarray) -> dict:
    t = np.asarray(t) * 1e3
    return {"n": int(t.size), "p50": float(np.median(t)), "p90": float(np.percentile(t, 90)),
            "p99": float(np.percentile(t, 99)), "p99.9": float(np.percentile(t, 99.9)), "max": float(t.max())}


def bench_inverse_dataset(path: str, n: int, n_single: int, workers: int) -> dict:
    """Dataset targets (fast-integrator final states; residual_tol from the dataset's rtol,
    :func:`moth_ocp.ocp.fast_target_residual_tol`, as ``moth-ocp inverse`` sets it):
    forward integrator and inverse batch on the same rows in one run, then one problem at a time."""
    import h5py

    from moth_ocp.ocp import InverseSettings, target_residual_tol

    with h5py.File(path, "r") as f:
        x0, xf, u = f["x0"][:n], f["xf"][:n], f["u"][:n]
        src_method = f.attrs.get("method")
        src_rtol = f.attrs.get("rtol")
    tg = xf[:, list(POSITION_INDEX)]
    tol = target_residual_tol(None if src_method is None else str(src_method), src_rtol)
    st = InverseSettings(residual_tol=tol)
    fwd = []
    for _ in range(2):
        t0 = time.perf_counter()
        simulate(x0, u, workers=workers)
        fwd.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    res = solve_inverse(x0, tg, settings=st, workers=workers)
    wall = time.perf_counter() - t0
    fallback = res.status != "Shooting_Converged"
    single, cpu = [], []
    for i in range(min(n_single, len(x0))):
        t1, c1 = time.perf_counter(), time.process_time()
        solve_inverse(x0[i], tg[i], settings=st, workers=1)
        single.append(time.perf_counter() - t1)
        cpu.append(time.process_time() - c1)
    fwd_rate = len(x0) / min(fwd)
    inv_rate = len(x0) / wall
    out = {"dataset": os.path.basename(path), "targets_made_by": str(src_method), "n": int(len(x0)),
           "workers": workers, "residual_tol": tol,
           "targets_rtol": None if src_rtol is None else float(src_rtol),
           "forward_traj_per_s": fwd_rate, "inverse_wall_s": wall, "inverse_problems_per_s": inv_rate,
           "forward_over_inverse": fwd_rate / inv_rate, "target_forward_over_inverse_max": 30.0,
           "fallback_rows": int(fallback.sum()), "fallback_fraction": float(fallback.mean()),
           "target_fallback_fraction_max": 5e-4, "success_rate": float(res.success.mean()),
           "amortised_ms": _pct(res.solve_time),
           "one_at_a_time_ms": _pct(np.array(single)) if single else None,
           "one_at_a_time_cpu_ms": _pct(np.array(cpu)) if cpu else None,
           "fallback_rows_solve_s": [float(t) for t in res.solve_time[fallback]],
           "note": "one_at_a_time_ms is wall time; on a loaded machine it exceeds the process CPU time "
                   "(one_at_a_time_cpu_ms) by the time the process waits for a core",
           "target_p99.9_ms_max": 20.0,
           "statuses": {s: int(np.sum(res.status == s)) for s in set(res.status)}}
    a, o = out["amortised_ms"], out["one_at_a_time_ms"]
    single_text = "no problem one at a time" if o is None else (
        f"one at a time (n={o['n']}) p50 {o['p50']:.2f} p90 {o['p90']:.2f} p99 {o['p99']:.2f} p99.9 "
        f"{o['p99.9']:.2f} max {o['max']:.2f} ms (CPU p50 {out['one_at_a_time_cpu_ms']['p50']:.2f} p99.9 "
        f"{out['one_at_a_time_cpu_ms']['p99.9']:.2f} ms)")
    print(f"inverse on {out['dataset']} ({n} rows, targets by {src_method}): fallback {out['fallback_rows']} "
          f"({out['fallback_fraction']:.3%}, {sum(out['fallback_rows_solve_s']):.1f} s of solve time), "
          f"success {out['success_rate']:.2%}; forward {fwd_rate:.0f} traj/s, "
          f"inverse {inv_rate:.0f} problems/s (ratio {out['forward_over_inverse']:.0f}); amortised p50 "
          f"{a['p50']:.2f} p99.9 {a['p99.9']:.2f} ms; {single_text}")
    return out


def bench_mpc(strokes: int, samples: int, horizon: int, seed: int) -> dict:
    task = mpc.flower_task(duration=strokes * 0.02)
    out = {}
    for name, ctrl in (("ipopt_mpc", mpc.MPCController(settings=mpc.MPCSettings(horizon=horizon))),
                       ("sampling", mpc.SamplingController(settings=mpc.SamplingSettings(n_samples=samples,
                                                                                          seed=seed)))):
        t0 = time.perf_counter()
        res = mpc.run_closed_loop(task, ctrl, strokes=strokes)
        s = res.summary()
        s["wall_s"] = time.perf_counter() - t0
        out[name] = s
        print(f"{name:10s}: RMS y {s['rms_y_cm']:.4f} cm  x {s['rms_x_cm']:.4f} cm  theta "
              f"{s['rms_theta_rad']:.4f} rad  compute/stroke median {s['stroke_time_median_s'] * 1e3:.1f} ms"
              f"  p90 {s['stroke_time_p90_s'] * 1e3:.1f} ms")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=200, help="inverse problems")
    ap.add_argument("--workers", type=int, default=1, help="processes for the inverse batch")
    ap.add_argument("--strokes", type=int, default=500, help="flower-task strokes (500 = 10 s)")
    ap.add_argument("--samples", type=int, default=2500)
    ap.add_argument("--horizon", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dataset", default=None, help="HDF5 dataset (moth-ocp generate) for dataset targets")
    ap.add_argument("--n-dataset", type=int, default=5000, help="dataset rows for the inverse batch")
    ap.add_argument("--n-single", type=int, default=1000, help="dataset rows solved one at a time")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results") / "inverse_mpc.json"))
    a = ap.parse_args(argv)
    result = {}
    if Path(a.out).exists():  # keep the sections this run does not re-measure
        result = json.loads(Path(a.out).read_text())
    result.update({"machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                               "loadavg": os.getloadavg()}, "args": vars(a)})
    if a.dataset:
        result["inverse_dataset"] = bench_inverse_dataset(a.dataset, a.n_dataset, a.n_single, a.workers)
    if a.n > 0:
        result["inverse"] = bench_inverse(a.n, a.seed, a.workers)
    if a.strokes > 0:
        result["flower"] = bench_mpc(a.strokes, a.samples, a.horizon, a.seed)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(result, indent=2))
    print(f"-> {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
