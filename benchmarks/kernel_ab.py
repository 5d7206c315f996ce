"""A/B of two compiled Rodas4 kernel libraries (e.g. main's and this branch's), one core,
interleaved, on the same trajectories: trajectories/s, steps, and how far the results differ.

    .venv/bin/python -m benchmarks.kernel_ab OLD.so NEW.so [--n 40000] [--rounds 3]
        [--rtol R (default integrate.FAST_RTOL)] [--labels A,B] [--out FILE.json]

The libraries are the cached ``moth_rodas4_*.so`` files of ``$MOTH_OCP_CACHE`` (``~/.cache/moth_ocp``);
``moth_ocp.integrate.compile_kernel()`` prints the current one's path.  Loaded machines give noisy
absolute rates; the ratio of interleaved rounds is the figure to read.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import sys
import time

import numpy as np

from benchmarks.throughput import samples
from moth_ocp.integrate import FAST_RTOL, TOLERANCE_SCALE


def load(path: str):
    k = ctypes.CDLL(path)
    dp, lp, ip = (np.ctypeslib.ndpointer(t, flags="C_CONTIGUOUS") for t in (np.float64, np.int64, np.int32))
    k.moth_rodas4.restype = ctypes.c_long
    k.moth_rodas4.argtypes = [ctypes.c_long, dp, dp, ctypes.c_int, dp, dp, ctypes.c_double, ctypes.c_double,
                              ctypes.c_double, ctypes.c_long, dp, dp, dp, lp, lp, ip]
    return k


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("libs", nargs="+", help="kernel shared libraries")
    ap.add_argument("--n", type=int, default=40000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--rtol", type=float, default=FAST_RTOL)
    ap.add_argument("--labels", default=None, help="comma-separated names of the libraries (e.g. commits)")
    ap.add_argument("--out", default=None, help="write the rates and ratios as JSON here")
    a = ap.parse_args(argv)
    labels = a.labels.split(",") if a.labels else list(a.libs)
    if len(labels) != len(a.libs):
        ap.error(f"--labels names {len(labels)} libraries, {len(a.libs)} given")
    x0, u = samples(a.n, 1)
    at = a.rtol * TOLERANCE_SCALE
    tg = np.array([0.02])
    kernels = [load(p) for p in a.libs]
    best = [np.inf] * len(kernels)
    rates: list[list[float]] = [[] for _ in kernels]
    steps = [0.0] * len(kernels)
    first = []
    for r in range(a.rounds):
        for i, k in enumerate(kernels):
            xs = np.empty((a.n, 1, 8))
            es, em = np.empty(a.n), np.empty(a.n)
            ns, nr = np.empty(a.n, np.int64), np.empty(a.n, np.int64)
            st = np.empty(a.n, np.int32)
            t = time.perf_counter()
            k.moth_rodas4(a.n, x0, u, 1, tg, at, a.rtol, 2e-6, 1e-12, 20000, xs, es, em, ns, nr, st)
            dt = time.perf_counter() - t
            best[i] = min(best[i], dt)
            rates[i].append(a.n / dt)
            steps[i] = float(ns.mean() + nr.mean())
            print(f"round {r} {a.libs[i]}: {a.n / dt:.0f} traj/s, {ns.mean():.2f} steps, "
                  f"{nr.mean():.3f} rejected, {(st != 0).sum()} uncertified", flush=True)
            if r == 0:
                first.append(xs[:, 0])
    args = argv if argv is not None else sys.argv[1:]
    out = {"command": "python -m benchmarks.kernel_ab " + " ".join(args),
           "n": a.n, "rounds": a.rounds, "rtol": a.rtol, "cpus": os.cpu_count(),
           "kernels": [{"label": labels[i], "library": os.path.basename(a.libs[i]),
                        "traj_per_s_rounds": rates[i], "traj_per_s_best": a.n / best[i],
                        "lane_steps_per_traj": steps[i]}
                       for i in range(len(kernels))], "vs_first": []}
    for i in range(1, len(kernels)):
        diff = float((np.abs(first[i] - first[0]) / np.abs(first[0]).max(axis=0)).max())
        print(f"{a.libs[i]} vs {a.libs[0]}: {best[0] / best[i]:.2f}x faster (best of {a.rounds}), "
              f"max scaled difference {diff:.1e}")
        out["vs_first"].append({"label": labels[i], "speedup_best": best[0] / best[i],
                                "max_scaled_difference": diff})
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(out, fh, indent=1)
        print(f"-> {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
