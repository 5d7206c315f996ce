"""`moth-ocp report RESULTS_DIR`: the report folder (index.md, index.html, figures/) from results files."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("results", help="results folder (e.g. the demo's output folder)")
    p.add_argument("--out", default=None, help="report folder (default RESULTS/report)")
    p.add_argument("--quiet", action="store_true",
                   help="no progress (a bar on a terminal, a line every 10 s or 10%% otherwise)")


def run(args: argparse.Namespace) -> int:
    from ..study import build_report

    path = build_report(args.results, args.out, progress=not args.quiet)
    print(f"report: {path} (and {path.with_name('index.md')})")
    return 0
