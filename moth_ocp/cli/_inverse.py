"""`moth-ocp inverse`: solve the inverse-control problem for every row of an HDF5 dataset or a CSV.

HDF5 input: datasets ``x0`` (N, 8) and ``xf`` (N, 8) (targets = xf[:, [x, y, theta, phi]]); rows
whose ``status`` is FAILED (2) are skipped; ``u`` (N, 3), when present, is stored alongside as the
generating controls.  CSV input: a header with columns x, xdot, y, ydot, theta, thetadot, phi,
phidot, x_f, y_f, theta_f, phi_f.  Output: HDF5 with controls, final_state, residual, status,
success, outcome, iterations, starts, solve_time, unique, cond and the inputs.
"""

from __future__ import annotations

import argparse

CSV_COLUMNS = ("x", "xdot", "y", "ydot", "theta", "thetadot", "phi", "phidot", "x_f", "y_f", "theta_f",
               "phi_f")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="HDF5 dataset (x0, xf[, u, status]) or CSV of problems")
    parser.add_argument("-o", "--output", required=True, help="output HDF5 file")
    parser.add_argument("--limit", type=int, default=None, help="solve only the first N problems")
    parser.add_argument("--workers", type=int, default=None, help="threads/processes (default: all cores)")
    parser.add_argument("--method", choices=("shooting", "collocation"), default="shooting",
                        help="shooting on the compiled integrator with Ipopt-collocation fallback "
                             "(default), or Ipopt collocation only")
    parser.add_argument("--F-max", type=float, default=44300.0, help="upper bound on F, g cm/s^2")
    parser.add_argument("--tau-max", type=float, default=1e5, help="bound on |tau|, g cm^2/s^2")
    parser.add_argument("--residual-tol", type=float, default=None,
                        help="success threshold on the final-position residual, cm / rad (default: "
                             "1e-6 for datasets made by the fast integrator, whose targets are only that "
                             "precise, else 1e-8)")
    parser.add_argument("--verify", action="store_true",
                        help="recompute final states and residuals with the CVODES reference")


def _read(path: str, limit):
    """(x0, target, u or None, method that made the targets or None)."""
    import numpy as np

    from ..integrate import Status
    from ..model import POSITION_INDEX

    method = None
    if path.lower().endswith(".csv"):
        with open(path, encoding="utf-8") as fh:
            header = [h.strip() for h in fh.readline().strip().split(",")]
        missing = [c for c in CSV_COLUMNS if c not in header]
        if missing:
            raise ValueError(f"{path}: missing CSV column(s) {missing}; need {list(CSV_COLUMNS)}")
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        if data.shape[1] != len(header):
            raise ValueError(f"{path}: {data.shape[1]} values per row but {len(header)} header columns")
        cols = [header.index(c) for c in CSV_COLUMNS]
        data = data[:, cols]
        x0, target, u = data[:, :8], data[:, 8:], None
    else:
        import h5py

        with h5py.File(path, "r") as f:
            for name in ("x0", "xf"):
                if name not in f:
                    raise ValueError(f"{path}: no dataset {name!r} (found {sorted(f.keys())})")
            x0 = f["x0"][:]
            xf = f["xf"][:]
            u = f["u"][:] if "u" in f else None
            keep = f["status"][:] != Status.FAILED if "status" in f else np.ones(len(x0), dtype=bool)
            method = f.attrs.get("method")
            method = method.decode() if isinstance(method, bytes) else method
        x0, target = x0[keep], xf[keep][:, list(POSITION_INDEX)]
        u = None if u is None else u[keep]
    if limit is not None:
        x0, target = x0[:limit], target[:limit]
        u = None if u is None else u[:limit]
    return x0, target, u, method


def run(args: argparse.Namespace) -> int:
    import h5py
    import numpy as np

    from .._util import check_output_path
    from ..ocp import InverseBounds, InverseSettings, solve_inverse

    check_output_path(args.output, "output")  # before any work: a read-only target fails now
    x0, target, u, made_by = _read(args.input, args.limit)
    if len(x0) == 0:
        raise ValueError(f"{args.input}: no problems to solve (0 rows after filtering)")
    bounds = InverseBounds(F=(0.0, args.F_max), tau=(-args.tau_max, args.tau_max))
    tol = args.residual_tol
    if tol is None:
        tol = 1e-6 if made_by == "fast" else 1e-8
    res = solve_inverse(x0, target, bounds=bounds,
                        settings=InverseSettings(method=args.method, residual_tol=tol),
                        workers=args.workers, verify=args.verify)
    with h5py.File(args.output, "w") as f:
        f["x0"] = x0
        f["target"] = target
        if u is not None:
            f["u_true"] = u
        for name in ("controls", "final_state", "residual", "success", "iterations", "starts", "solve_time",
                     "unique", "cond"):
            f[name] = getattr(res, name)
        f["status"] = np.array([s.encode() for s in res.status], dtype="S40")
        f["outcome"] = np.array([s.encode() for s in res.outcome], dtype="S16")
        f.attrs["verified"] = bool(args.verify)
        f.attrs["residual_tol"] = tol
        f.attrs["units"] = "controls: F g*cm/s^2, alpha rad, tau g*cm^2/s^2; residual cm / rad"
    n = len(res)
    t = res.solve_time
    print(f"{n} problems: success {res.success.mean():.2%}, unique {res.unique.mean():.2%}, "
          f"solve time p50 {np.median(t) * 1e3:.1f} ms, p99 {np.percentile(t, 99) * 1e3:.1f} ms, "
          f"max residual {np.max(res.residual):.2e} -> {args.output}")
    return 0 if res.success.all() else 1
