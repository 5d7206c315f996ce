"""`moth-ocp demo`: the main job on a small embedded default (generate, validate, summarise)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="demo_output", help="output folder (default demo_output)")
    p.add_argument("--n", type=int, default=20000, help="trajectories to generate (default 20000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")


def run(args: argparse.Namespace) -> int:
    import os
    import time

    from ._datasets import DatasetSpec, generate_dataset, validate_dataset

    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "dataset.h5")
    t0 = time.perf_counter()
    res = generate_dataset(path, DatasetSpec(n=args.n, seed=args.seed),
                           workers=args.workers or os.cpu_count() or 1, progress=True, log=print)
    print(f"generated {res.n_rows} trajectories in {time.perf_counter() - t0:.1f} s -> {path}")
    rep = validate_dataset(path, check_rows=100)
    print(rep.summary())
    return 0 if rep.ok else 1
