"""`moth-ocp inverse`: solve the inverse-control problem for every row of an HDF5 dataset or a CSV.

HDF5 input: datasets ``x0`` (N, 8) and ``xf`` (N, 8) (targets = xf[:, [x, y, theta, phi]]); rows
whose ``status`` is FAILED (2) are skipped; ``u`` (N, 3), when present, is stored alongside as the
generating controls.  CSV input: a header with columns x, xdot, y, ydot, theta, thetadot, phi,
phidot, x_f, y_f, theta_f, phi_f.  Output: HDF5 with controls, final_state, residual, status,
success, outcome, iterations, starts, solve_time, unique, cond, fallback (the row left the
shooting path for Ipopt) and the inputs; per-dataset ``units`` attributes; root attributes with the
settings (JSON), the source file's name and sha256 digest, and the fallback count.

Rows are solved in chunks (``--chunk-size``) and each finished chunk is written atomically to the
journal ``OUTPUT.parts/`` at once (the output streams to disk; nothing is held back to the end); a
run killed at any point (even SIGKILL) and started again with the same input and settings resumes
from the finished chunks and writes the same file.  The HDF5 file is assembled from the journal in
chunks and appears under its name atomically.  Progress: a tqdm bar with total and ETA on a
terminal, else a plain line every 10 s; ``--quiet`` for neither.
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
                             "for datasets made by the fast integrator 6 x its rtol, the precision of their "
                             "targets (3e-6 at the default rtol 5e-7), else 1e-8)")
    parser.add_argument("--verify", action="store_true",
                        help="recompute final states and residuals with the CVODES reference")
    parser.add_argument("--chunk-size", type=int, default=512,
                        help="problems per chunk: the unit of streaming to the journal and of resumption")
    parser.add_argument("--ipopt-time-budget", type=float, default=1.0,
                        help="seconds the Ipopt fallback may spend on one problem")
    parser.add_argument("--quiet", action="store_true", help="no progress or summary output")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing output file (an unfinished run resumes without it)")


def _read(path: str, limit):
    """(x0, target, u or None, method that made the targets or None, its rtol or None)."""
    import os

    import numpy as np

    from ..integrate import Status
    from ..model import POSITION_INDEX

    method = rtol = None
    if not os.path.exists(path):
        raise FileNotFoundError(f"input {path} does not exist (a dataset of 'moth-ocp generate' or a CSV "
                                "of problems)")
    if os.path.isdir(path):
        raise ValueError(f"input {path} is a directory, not a dataset or CSV file")
    if path.lower().endswith(".csv"):
        with open(path, encoding="utf-8") as fh:
            header = [h.strip() for h in fh.readline().strip().split(",")]
        missing = [c for c in CSV_COLUMNS if c not in header]
        if missing:
            raise ValueError(f"{path}: missing CSV column(s) {missing}; need {list(CSV_COLUMNS)}")
        try:
            data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        except ValueError as e:
            raise ValueError(f"{path}: {_csv_error(str(e), header)}") from None
        if data.shape[1] != len(header):
            raise ValueError(f"{path}: {data.shape[1]} values per row but {len(header)} header columns")
        cols = [header.index(c) for c in CSV_COLUMNS]
        data = data[:, cols]
        x0, target, u = data[:, :8], data[:, 8:], None
    else:
        import h5py

        try:
            f = h5py.File(path, "r")
        except OSError as e:
            raise ValueError(f"{path} is not a readable HDF5 file ({e}); the input is a dataset of "
                             "'moth-ocp generate' or a CSV of problems (name ending in .csv)") from None
        with f:
            for name in ("x0", "xf"):
                if name not in f:
                    raise ValueError(f"{path}: no dataset {name!r} (found {sorted(f.keys())})")
            x0 = f["x0"][:]
            xf = f["xf"][:]
            u = f["u"][:] if "u" in f else None
            keep = f["status"][:] != Status.FAILED if "status" in f else np.ones(len(x0), dtype=bool)
            method = f.attrs.get("method")
            method = method.decode() if isinstance(method, bytes) else method
            rtol = f.attrs.get("rtol")
            rtol = None if rtol is None else float(rtol)
        x0, target = x0[keep], xf[keep][:, list(POSITION_INDEX)]
        u = None if u is None else u[keep]
    if limit is not None:
        x0, target = x0[:limit], target[:limit]
        u = None if u is None else u[:limit]
    return x0, target, u, method, rtol


def _csv_error(msg: str, header: list[str]) -> str:
    """numpy.loadtxt's message with the file's own line and the column's name (numpy counts the
    data rows from 0 below the skipped header, and the columns from 1)."""
    import re

    m = re.search(r"(.*) at row (\d+), column (\d+)", msg)
    if not m:
        return f"not a CSV of numbers below its header ({msg})"
    line, col = int(m.group(2)) + 2, int(m.group(3))
    name = f" ({header[col - 1]})" if 1 <= col <= len(header) else ""
    return f"line {line}, column {col}{name}: {m.group(1).strip()}"


ROW_FIELDS = ("controls", "final_state", "residual", "success", "iterations", "starts", "solve_time",
              "unique", "cond")
UNITS = {"x0": "cm, cm/s, cm, cm/s, rad, rad/s, rad, rad/s (STATE_NAMES order)",
         "target": "x_f cm, y_f cm, theta_f rad, phi_f rad",
         "u_true": "F g*cm/s^2, alpha rad, tau g*cm^2/s^2",
         "controls": "F g*cm/s^2, alpha rad, tau g*cm^2/s^2",
         "final_state": "cm, cm/s, cm, cm/s, rad, rad/s, rad, rad/s (STATE_NAMES order)",
         "residual": "max |position(T) - target|, cm / rad", "solve_time": "s (per problem, amortised "
         "over a shooting batch; the Ipopt fallback's own time added)", "cond": "1",
         "iterations": "shooting kernel calls + Ipopt iterations", "starts": "Ipopt starts tried"}


def _sha256(path: str) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class _Progress:
    """tqdm on a terminal, else a plain line every ``every`` s (total, rate, ETA); nothing if quiet."""

    def __init__(self, total: int, initial: int, quiet: bool, every: float = 10.0):
        import sys
        import time

        self.total, self.done, self.quiet, self.every = total, initial, quiet, every
        self.t0 = self.last = time.monotonic()
        self.start_done = initial
        self.bar = None
        if not quiet and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=initial, unit="problem", file=sys.stderr, dynamic_ncols=True,
                            desc="inverse")

    def update(self, k: int, fallbacks: int) -> None:
        import sys
        import time

        self.done += k
        if self.quiet:
            return
        if self.bar is not None:
            self.bar.update(k)
            self.bar.set_postfix(fallback=fallbacks, refresh=False)
            return
        now = time.monotonic()
        if now - self.last >= self.every or self.done >= self.total:
            self.last = now
            rate = (self.done - self.start_done) / max(now - self.t0, 1e-9)
            eta = (self.total - self.done) / rate if rate > 0 else float("inf")
            print(f"inverse: {self.done}/{self.total} problems ({self.done / max(self.total, 1):.1%}), "
                  f"{rate:.0f}/s, ETA {eta:.0f} s, fallback to Ipopt {fallbacks}",
                  file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run(args: argparse.Namespace) -> int:
    import json
    import os
    import shutil
    import sys

    import h5py
    import numpy as np

    from .._util import FileLock, atomic_write, check_output_path, committed_temp
    from .._version import __version__
    from ..data import add_dimensions, attach, refuse_overwrite, write_header
    from ..model import CONTROL_NAMES, STATE_NAMES, MothParams
    from ..ocp import TARGET_NAMES, InverseBounds, InverseSettings, solve_inverse, target_residual_tol

    check_output_path(args.output, "output")  # before any work: a read-only target fails now
    refuse_overwrite(args.output, args.overwrite, how="--overwrite")
    x0, target, u, made_by, made_rtol = _read(args.input, args.limit)
    n = len(x0)
    if n == 0:
        raise ValueError(f"{args.input}: no problems to solve (0 rows after filtering)")
    bounds = InverseBounds(F=(0.0, args.F_max), tau=(-args.tau_max, args.tau_max))
    tol = target_residual_tol(made_by, made_rtol) if args.residual_tol is None else args.residual_tol
    settings = InverseSettings(method=args.method, residual_tol=tol, time_budget=args.ipopt_time_budget)
    chunk = int(args.chunk_size)
    if chunk < 1:
        raise ValueError(f"--chunk-size must be >= 1, got {chunk}")
    source = {"name": os.path.basename(args.input), "sha256": _sha256(args.input), "rows": int(n),
              "limit": args.limit, "targets_made_by": made_by}
    setting_attrs = {"method": args.method, "residual_tol": tol, "F_bounds": list(bounds.F),
                     "tau_bounds": list(bounds.tau), "verify": bool(args.verify),
                     "ipopt_time_budget_s": args.ipopt_time_budget, "chunk_size": chunk,
                     "package_version": __version__}
    manifest = {"format": "moth_ocp.inverse/1", "source": source, "settings": setting_attrs}
    journal = args.output + ".parts"
    os.makedirs(journal, exist_ok=True)
    nchunks = (n + chunk - 1) // chunk
    log = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    with FileLock(journal, f"another 'moth-ocp inverse' is writing {journal} right now", create=False):
        mpath = os.path.join(journal, "manifest.json")
        old = None
        if os.path.exists(mpath):
            try:
                with open(mpath, encoding="utf-8") as fh:
                    old = json.load(fh)
            except (OSError, ValueError):
                old = None
        if old != manifest:
            if old is not None or os.listdir(journal):
                log(f"discarding the unfinished job in {journal} (other input or settings)")
            for f in os.listdir(journal):
                os.remove(os.path.join(journal, f))
            atomic_write(mpath, lambda fh: fh.write(json.dumps(manifest, sort_keys=True).encode()))

        def part(i):
            return os.path.join(journal, f"part-{i:08d}.npz")

        done = [i for i in range(nchunks) if os.path.exists(part(i))]
        if done:
            log(f"resuming: {len(done)} of {nchunks} chunks already in {journal}")
        done_rows = sum(min(chunk, n - i * chunk) for i in done)
        fallbacks = 0
        for i in done:
            with np.load(part(i)) as z:
                fallbacks += int(z["fallback"].sum())
        prog = _Progress(n, done_rows, args.quiet)
        try:
            for i in range(nchunks):
                if os.path.exists(part(i)):
                    continue
                lo, hi = i * chunk, min(n, (i + 1) * chunk)
                res = solve_inverse(x0[lo:hi], target[lo:hi], bounds=bounds, settings=settings,
                                    workers=args.workers, verify=args.verify)
                arrays = {k: getattr(res, k) for k in ROW_FIELDS}
                arrays["status"] = np.array([s.encode() for s in res.status], dtype="S40")
                arrays["outcome"] = np.array([s.encode() for s in res.outcome], dtype="S16")
                arrays["fallback"] = res.status != "Shooting_Converged"
                fallbacks += int(arrays["fallback"].sum())
                atomic_write(part(i), lambda fh, a=arrays: np.savez(fh, **a))
                prog.update(hi - lo, fallbacks)
        finally:
            prog.close()
        # assemble: stream the parts into the HDF5 file (whole chunks at a time), then rename
        first = np.load(part(0)) if nchunks else None
        totals = {"success": 0, "unique": 0, "fallback": 0}
        resid_max = 0.0
        times = []
        # O_EXCL in the target directory: never follows a planted link
        with committed_temp(args.output) as tmp:
            with h5py.File(tmp, "w") as f:
                write_header(f, "moth_ocp.inverse", 1, params=MothParams(), settings=setting_attrs,
                             source=source)
                add_dimensions(f, {"row": n, "state": STATE_NAMES, "control": CONTROL_NAMES,
                                   "target_var": TARGET_NAMES})
                f["x0"] = x0
                f["target"] = target
                if u is not None:
                    f["u_true"] = u
                dsets = {}
                if first is not None:
                    for k in (*ROW_FIELDS, "status", "outcome", "fallback"):
                        a = first[k]
                        dsets[k] = f.create_dataset(k, shape=(n, *a.shape[1:]), dtype=a.dtype,
                                                    chunks=(min(n, max(chunk, 1)), *a.shape[1:]))
                    first.close()
                for i in range(nchunks):
                    lo, hi = i * chunk, min(n, (i + 1) * chunk)
                    with np.load(part(i)) as z:
                        for k, d in dsets.items():
                            d[lo:hi] = z[k]
                        totals["success"] += int(z["success"].sum())
                        totals["unique"] += int(z["unique"].sum())
                        totals["fallback"] += int(z["fallback"].sum())
                        resid_max = max(resid_max, float(np.max(z["residual"], initial=0.0)))
                        times.append(z["solve_time"])
                for k, unit in UNITS.items():
                    if k in f:
                        f[k].attrs["units"] = unit
                f.attrs["verified"] = bool(args.verify)
                f.attrs["residual_tol"] = tol
                f.attrs["units"] = "controls: F g*cm/s^2, alpha rad, tau g*cm^2/s^2; residual cm / rad"
                f.attrs["settings"] = json.dumps(setting_attrs, sort_keys=True)
                f.attrs["source_name"] = source["name"]
                f.attrs["source_sha256"] = source["sha256"]
                f.attrs["source_rows"] = n
                f.attrs["solved_by_shooting"] = n - totals["fallback"]
                f.attrs["fallback_rows"] = totals["fallback"]
                dims = {"x0": ("row", "state"), "target": ("row", "target_var"), "u_true": ("row", "control"),
                        "controls": ("row", "control"), "final_state": ("row", "state")}
                for k in f:
                    if isinstance(f[k], h5py.Dataset) and k not in ("row", "state", "control", "target_var"):
                        attach(f[k], dims.get(k, ("row",)))
    shutil.rmtree(journal, ignore_errors=True)
    t = np.concatenate(times) if times else np.zeros(0)
    if not args.quiet:
        print(f"{n} problems: success {totals['success'] / max(n, 1):.2%}, unique "
              f"{totals['unique'] / max(n, 1):.2%}, fallback to Ipopt {totals['fallback']} "
              f"({totals['fallback'] / max(n, 1):.3%}), solve time p50 {np.median(t) * 1e3:.1f} ms, "
              f"p99 {np.percentile(t, 99) * 1e3:.1f} ms, max residual {resid_max:.2e} -> {args.output}")
    return 0 if totals["success"] == n else 1
