"""`moth-ocp export-c NETWORKS_FILE --out DIR [--index I]`: one network as dependency-free C99
(source and header; weights baked in, physical inputs and outputs)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "networks", help="networks file (.h5/.npz) written by `moth-ocp train` or nets.save_networks"
    )
    p.add_argument("--out", required=True, help="output folder for NAME.c and NAME.h")
    p.add_argument("--index", type=int, default=0, help="which of the stacked networks (default 0)")
    p.add_argument("--name", default="predict", help="C function name (default predict)")
    p.add_argument("--arithmetic", choices=("double", "float"), default="double",
                   help="arithmetic inside the network (default double; float is ~2x faster with AVX-512)")
    p.add_argument(
        "--scalers",
        default=None,
        help="scalers JSON (moth_ocp.data.save_scalers) when the networks file holds none "
        "(default: the file's own)",
    )


def run(args: argparse.Namespace) -> int:
    from ..inference import export_network_c

    r = export_network_c(args.networks, args.out, index=args.index, name=args.name, scalers_file=args.scalers,
                         arithmetic=args.arithmetic)
    print(
        f"{r['c']} and {r['h']}: int {r['function']}(const double in[{r['sizes'][0]}], "
        f"double out[{r['sizes'][-1]}]); {r['nnz_after']} weights after compaction "
        f"({r['nnz_pruned']} nonzero of {r['n_dense']})"
    )
    return 0
