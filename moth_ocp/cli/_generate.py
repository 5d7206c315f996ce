"""`moth-ocp generate` and `moth-ocp validate`.  Heavy imports happen inside the run functions."""

from __future__ import annotations

import argparse
import os
import sys


def _count(s: str) -> int:
    """An integer, also written like 1e6 or 10_000_000."""
    try:
        return int(s.replace("_", ""))
    except ValueError:
        pass
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {s!r}") from None
    if not v.is_integer():
        raise argparse.ArgumentTypeError(f"not an integer: {s!r}")
    return int(v)


def add_arguments_generate(p: argparse.ArgumentParser) -> None:
    p.description = ("Sample initial states and controls from the Table S3 box, integrate one wing "
                     "stroke, and stream the rows to an HDF5 file.  Interrupted (Ctrl-C, SIGKILL), the "
                     "same command resumes; the finished file is identical to an uninterrupted run and "
                     "does not depend on --workers or --chunk-size.")
    p.add_argument("--n", type=_count, required=True, help="number of trajectories (rows)")
    p.add_argument("--seed", type=_count, default=0, help="random seed (default 0)")
    p.add_argument("--out", required=True, help="output HDF5 file")
    p.add_argument("--method", choices=("fast", "reference"), default="fast",
                   help="integrator (default fast; reference = CVODES)")
    p.add_argument("--rtol", type=float, default=None, help="relative tolerance (default per method)")
    p.add_argument("--atol", type=float, default=None, help="absolute tolerance (default per method)")
    p.add_argument("--workers", type=_count, default=None,
                   help="chunks integrated at once (default: all cores): threads for the fast method, "
                        "worker processes for the reference method; 1 = one at a time in this process")
    p.add_argument("--threads", type=_count, default=1, help="integrator threads per worker (default 1)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                   help="run the chunks on this Dask scheduler's cluster (the file is the same)")
    p.add_argument("--chunk-size", type=_count, default=None,
                   help="rows per work chunk, the unit of resumption (default 16384)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="override a model parameter (MothParams field), e.g. --param K=23000; repeatable")
    p.add_argument("--scale", type=float, default=None,
                   help="body-size scale factor s for every length (before --param; default: 1, none)")
    p.add_argument("--range", action="append", default=[], metavar="NAME=LOW,HIGH",
                   help="override a sampling range (SamplingRanges field), e.g. --range tau=-1e5,1e5")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing output / discard an unfinished job with other settings")
    p.add_argument("--quiet", action="store_true",
                   help="no progress (a bar on a terminal, a line every 10 s or 10%% otherwise) or messages")


def _parse_params(items: list[str], scale: float | None):
    from dataclasses import fields

    from ..model import MothParams

    p = MothParams()
    if scale is not None:
        p = p.scaled(scale)
    names = [f.name for f in fields(MothParams)]
    changes = {}
    for item in items:
        name, sep, val = item.partition("=")
        name = name.strip()
        if not sep:
            raise ValueError(f"--param {item!r}: expected NAME=VALUE")
        if name not in names:
            raise ValueError(f"--param {item!r}: unknown parameter {name!r}; known: {', '.join(names)}")
        try:
            changes[name] = float(val)
        except ValueError:
            raise ValueError(f"--param {item!r}: {val!r} is not a number") from None
    return p.replace(**changes) if changes else p


def _parse_ranges(items: list[str]):
    from dataclasses import fields

    from ..model import SamplingRanges

    names = [f.name for f in fields(SamplingRanges)]
    changes = {}
    for item in items:
        name, sep, val = item.partition("=")
        name = name.strip()
        if not sep:
            raise ValueError(f"--range {item!r}: expected NAME=LOW,HIGH")
        if name not in names:
            raise ValueError(f"--range {item!r}: unknown range {name!r}; known: {', '.join(names)}")
        parts = val.split(",")
        if len(parts) != 2:
            raise ValueError(f"--range {item!r}: expected two numbers LOW,HIGH")
        try:
            changes[name] = (float(parts[0]), float(parts[1]))
        except ValueError:
            raise ValueError(f"--range {item!r}: LOW,HIGH must be numbers") from None
    return SamplingRanges().replace(**changes) if changes else SamplingRanges()


def run_generate(args: argparse.Namespace) -> int:
    from ..data import DEFAULT_CHUNK_SIZE, DatasetSpec, generate_dataset

    if args.n <= 0:
        raise ValueError(f"--n must be a positive number of rows, got {args.n}")
    chunk = DEFAULT_CHUNK_SIZE if args.chunk_size is None else args.chunk_size
    if chunk <= 0:
        raise ValueError(f"--chunk-size must be >= 1, got {chunk}")
    workers = (os.cpu_count() or 1) if args.workers is None else args.workers
    if workers <= 0:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    if args.threads <= 0:
        raise ValueError(f"--threads must be >= 1, got {args.threads}")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    spec = DatasetSpec(n=args.n, seed=args.seed, params=_parse_params(args.param, args.scale),
                       ranges=_parse_ranges(args.range), method=args.method, rtol=args.rtol, atol=args.atol)
    quiet = args.quiet
    log = (lambda msg: None) if quiet else (lambda msg: print(f"moth-ocp generate: {msg}", file=sys.stderr))
    progress = not quiet
    res = generate_dataset(args.out, spec, chunk_size=chunk, workers=workers, threads=args.threads,
                           overwrite=args.overwrite, progress=progress, log=log, scheduler=args.scheduler,
                           remedy="--overwrite")
    if not quiet:
        counts = ", ".join(f"{k} {v}" for k, v in res.counts.items())
        if res.already_complete:
            print(f"{res.path}: already complete ({res.n_rows} rows; {counts})")
        else:
            rate = res.n_rows / res.elapsed_s if res.elapsed_s > 0 else float("inf")
            print(f"wrote {res.path}: {res.n_rows} rows ({counts}); {res.chunks_computed} chunks computed, "
                  f"{res.chunks_resumed} resumed; {res.elapsed_s:.1f} s ({rate:.0f} rows/s overall)")
    return 0


def add_arguments_validate(p: argparse.ArgumentParser) -> None:
    p.description = ("Check a dataset file (format, shapes, dtypes, status, finiteness, sampling box, "
                     "inputs against the seed) and print a summary; exit 1 if it is invalid.")
    p.add_argument("file", help="HDF5 dataset")
    p.add_argument("--check", type=_count, default=0, metavar="K",
                   help="re-integrate K random certified rows with the reference and report the error")
    p.add_argument("--check-seed", type=_count, default=0, help="seed for picking the re-checked rows")
    p.add_argument("--tol", type=float, default=1e-6,
                   help="max scaled error allowed in the re-integration check (default 1e-6)")
    p.add_argument("--no-check-inputs", action="store_true",
                   help="skip regenerating the inputs from the seed")


def run_validate(args: argparse.Namespace) -> int:
    from ..data import validate_dataset

    if args.check < 0:
        raise ValueError(f"--check must be >= 0, got {args.check}")
    rep = validate_dataset(args.file, check_rows=args.check, check_seed=args.check_seed, tol=args.tol,
                           check_inputs=not args.no_check_inputs)
    print(rep.summary())
    return 0 if rep.ok else 1
