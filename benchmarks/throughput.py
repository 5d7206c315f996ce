"""Throughput of the fast integrator against the seed pipeline and CasADi CVODES (issue 2).

    .venv/bin/python -m benchmarks.throughput [--n-fast 200000] [--n-slow 4000]

Prints trajectories per second, the ratios, and each method's max scaled error against the
project reference set (tests/data/reference_trajectories.npz; errors per state scaled by that
state's largest magnitude in the set), plus the fast method's uncertified count and its error
against CVODES at 1e-12 on fresh samples.  Writes benchmarks/results/throughput.json.

Its seed pipeline's right-hand side is our compiled CasADi graph translated to numba
(``_odeint_seed``), which is faster than a rebuild typed from the equations;
``benchmarks.throughput_issue12`` times that independent rebuild (``_odeint_seed_independent``)
in the same run as the fast method (issue 12).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import time
from pathlib import Path

import casadi as ca
import numpy as np

import moth_ocp as mo
from benchmarks import _odeint_seed

ROOT = Path(__file__).resolve().parent.parent
REF = ROOT / "tests" / "data" / "reference_trajectories.npz"


def samples(n: int, seed: int):
    rng = np.random.default_rng(seed)
    r = mo.SamplingRanges()
    lo, hi = r.state_bounds()
    x0 = rng.uniform(lo, hi, (n, 8))
    lo, hi = r.control_bounds()
    return x0, rng.uniform(lo, hi, (n, 3))


def scaled_error(xf, ref):
    scale = np.abs(ref).max(axis=0)
    return float((np.abs(xf - ref) / scale).max())


def odeint_pool(x0, u, workers: int, pool) -> np.ndarray:
    parts = np.array_split(np.arange(len(x0)), workers * 4)
    res = pool.map(_odeint_seed.integrate_rows, [(x0[p], u[p], 0.02) for p in parts])
    return np.concatenate(res)


def cvodes_map(x0, u, rtol: float, workers: int) -> np.ndarray:
    m = mo.build_model()
    f = ca.integrator("cv", "cvodes", {"x": m.x, "p": m.u, "ode": m.xdot}, 0.0, 0.02,
                      {"abstol": rtol, "reltol": rtol, "max_num_steps": 100000})
    F = f.map(len(x0), "thread", workers)
    return np.array(F(x0=x0.T, p=u.T)["xf"]).T


def timed(fn, *a):
    t = time.perf_counter()
    out = fn(*a)
    return out, time.perf_counter() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n-fast", type=int, default=200_000, help="trajectories timed for the fast method")
    ap.add_argument("--n-slow", type=int, default=4000, help="trajectories timed for odeint and CVODES")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "throughput.json"))
    args = ap.parse_args(argv)
    ref = np.load(REF, allow_pickle=False)
    rx0, ru, rxf = ref["x0"], ref["u"], ref["xf"]
    W = args.workers
    res: dict = {"machine": {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
                             "workers": W}}

    # fast method (compile outside the timing)
    mo.simulate(rx0[:8], ru[:8])
    x0, u = samples(args.n_fast, 1)
    fast, dt = timed(lambda: mo.simulate(x0, u, workers=W))
    xr = mo.simulate(rx0, ru)
    xs, us = samples(2000, 2)
    cv12 = mo.simulate(xs, us, method="reference")
    fr = mo.simulate(xs, us)
    res["fast"] = {"n": args.n_fast, "seconds": dt, "traj_per_s": args.n_fast / dt,
                   "uncertified": int(fast.info["uncertified"]),
                   "fallback": int(fast.info["fallback"]),
                   "failed": int((fast.status == mo.Status.FAILED).sum()),
                   "steps_mean": fast.info["steps_mean"], "rtol": fast.info["rtol"],
                   "max_scaled_error_reference_set": scaled_error(xr.xf, rxf),
                   "max_scaled_error_fresh_2000_vs_cvodes_1e-12": scaled_error(fr.xf, cv12.xf)}

    # seed pipeline: odeint defaults, numba right-hand side, process pool over all cores
    ctx = mp.get_context("spawn")
    with ctx.Pool(W, initializer=_odeint_seed.init_worker) as pool:
        odeint_pool(rx0[:W * 4], ru[:W * 4], W, pool)  # warm up every worker
        xo, _ = timed(odeint_pool, rx0, ru, W, pool)
        _, dto = timed(odeint_pool, x0[: args.n_slow], u[: args.n_slow], W, pool)
    res["seed_odeint"] = {"n": args.n_slow, "seconds": dto, "traj_per_s": args.n_slow / dto,
                          "max_scaled_error_reference_set": scaled_error(xo, rxf),
                          "certified": "no status at all (odeint warnings only)"}

    # CasADi CVODES through map(N, 'thread', W) at rtol 1e-8, and our reference at 1e-12
    cvodes_map(rx0[:4], ru[:4], 1e-8, W)
    _, dtc = timed(cvodes_map, x0[: args.n_slow], u[: args.n_slow], 1e-8, W)
    xc = cvodes_map(rx0, ru, 1e-8, W)
    res["cvodes_1e-8"] = {"n": args.n_slow, "seconds": dtc, "traj_per_s": args.n_slow / dtc,
                          "max_scaled_error_reference_set": scaled_error(xc, rxf)}
    xref, dtr = timed(lambda: mo.simulate(rx0, ru, method="reference", workers=W))
    res["reference_cvodes_1e-12"] = {"n": len(rx0), "seconds": dtr, "traj_per_s": len(rx0) / dtr,
                                     "max_scaled_error_reference_set": scaled_error(xref.xf, rxf)}

    f = res["fast"]["traj_per_s"]
    res["ratios"] = {"fast_over_seed_odeint": f / res["seed_odeint"]["traj_per_s"],
                     "fast_over_cvodes_1e-8": f / res["cvodes_1e-8"]["traj_per_s"]}
    res["target"] = {"ratio_over_seed": 100, "max_scaled_error": 1e-6, "uncertified": 0,
                     "met": bool(res["ratios"]["fast_over_seed_odeint"] >= 100
                                 and res["fast"]["max_scaled_error_reference_set"] <= 1e-6
                                 and res["fast"]["failed"] == 0)}

    print(f"{'method':28s} {'traj/s':>12s} {'max scaled err (ref set)':>26s}")
    for k in ("fast", "seed_odeint", "cvodes_1e-8", "reference_cvodes_1e-12"):
        print(f"{k:28s} {res[k]['traj_per_s']:12.0f} {res[k]['max_scaled_error_reference_set']:26.2e}")
    print(f"fast / seed odeint: {res['ratios']['fast_over_seed_odeint']:.0f}x;  fast / CVODES 1e-8: "
          f"{res['ratios']['fast_over_cvodes_1e-8']:.0f}x;  uncertified {res['fast']['uncertified']} of "
          f"{args.n_fast} (fallback {res['fast']['fallback']}, failed {res['fast']['failed']});  "
          "fresh-sample error vs CVODES 1e-12: "
          f"{res['fast']['max_scaled_error_fresh_2000_vs_cvodes_1e-12']:.2e}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
