"""`moth-ocp` command line.  Each subcommand lives in its own module with ``add_arguments(parser)``
and ``run(args) -> int``; modules are imported only when their subcommand runs."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from ._formats import EPILOGS, HelpFormatter, normalise_flags

if TYPE_CHECKING:
    from ._stages import StageLedger, StaleStageError

__all__ = ["main", "console_main", "build_parser", "SUBCOMMANDS", "StageLedger", "StaleStageError"]


def __getattr__(name: str) -> Any:
    """StageLedger and StaleStageError load on first use (``moth-ocp --help`` needs no numpy)."""
    if name in ("StageLedger", "StaleStageError"):
        from . import _stages

        return getattr(_stages, name)
    raise AttributeError(f"module 'moth_ocp.cli' has no attribute {name!r}")

# name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("moth_ocp.cli._demo", "run the main pipeline on a small embedded default"),
    "generate": ("moth_ocp.cli._generate", "generate an HDF5 dataset of trajectories"),
    "validate": ("moth_ocp.cli._generate", "check an HDF5 dataset and print a summary"),
    "report": ("moth_ocp.cli._report", "write the report (markdown, HTML, figures) from a results folder"),
    "inverse": ("moth_ocp.cli._inverse", "solve inverse-control problems (shooting + Ipopt collocation)"),
    "mpc": ("moth_ocp.cli._mpc", "closed-loop MPC (Ipopt, the sampling baseline or a policy network)"),
    "policy": ("moth_ocp.cli._policy", "build a pruned policy network imitating the MPC (data, training)"),
    "train": ("moth_ocp.cli._nets", "train dense networks on a dataset"),
    "prune": ("moth_ocp.cli._nets", "sequential magnitude pruning of trained networks"),
    "montecarlo": ("moth_ocp.cli._nets", "Monte Carlo study over random initialisations"),
    "analyze": ("moth_ocp.cli._nets", "optimal sparsity and layer analysis of a Monte Carlo run"),
    "serve": ("moth_ocp.cli._serve", "HTTP API: simulate, inverse and dataset jobs"),
    "export-c": ("moth_ocp.cli._export", "write one network as dependency-free C99 (weights baked in)"),
    "cache": ("moth_ocp.cli._cache",
              "the compiled-kernel cache: --info (location, size, limits), --prune, --clear"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="moth-ocp", description="Optimal control of hawkmoth flight and sparse neural controllers "
        "learnt from it.  `moth-ocp COMMAND --help` describes each command.")
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (modname, helptext) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=helptext, description=helptext, formatter_class=HelpFormatter,
                           epilog=EPILOGS.get(name))
        p.set_defaults(_module=modname, _name=name)
        try:
            mod = importlib.import_module(modname)
        except ImportError as e:  # a missing optional dependency only disables its subcommand
            p.set_defaults(_import_error=f"{name} is unavailable: {e}")
            continue
        add_arguments: Callable[[argparse.ArgumentParser], None] = (
            getattr(mod, f"add_arguments_{name}", None) or mod.add_arguments)
        add_arguments(p)
        p.formatter_class = HelpFormatter
        normalise_flags(p)
    return parser


# what an interrupted command keeps (the others write their output at the end, in one piece)
_RESUME = "run the same command again to resume"
_AFTER_INTERRUPT = {"generate": _RESUME, "inverse": _RESUME, "montecarlo": _RESUME, "policy": _RESUME,
                    "demo": "run the same command again: the finished stages are reused"}
_NOT_RESUMABLE = "no output was written (this command does not resume: run it again)"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from .._version import __version__

        print(__version__)
        return 0
    if not args.command:
        parser.print_help()
        return 2
    if getattr(args, "_import_error", None):
        print(f"moth-ocp: {args._import_error}", file=sys.stderr)
        return 2
    mod = importlib.import_module(args._module)
    runner: Callable[[argparse.Namespace], int | None] = (
        getattr(mod, f"run_{args._name}", None) or mod.run)
    try:
        return int(runner(args) or 0)
    except KeyboardInterrupt:
        print(f"interrupted; {_AFTER_INTERRUPT.get(args._name, _NOT_RESUMABLE)}", file=sys.stderr)
        return 130
    except (ValueError, TypeError, FileNotFoundError, OSError) as e:
        print(f"moth-ocp {args._name}: error: {e}", file=sys.stderr)
        return 2


def console_main() -> None:
    """The ``moth-ocp`` executable (and ``python -m moth_ocp.cli``): :func:`main`, then exit.

    Before the interpreter shuts down, every object is moved out of the garbage collector's reach
    (``gc.freeze``): the shutdown's collections then have nothing to traverse, which after a
    ``generate`` (numpy, h5py, CasADi and the job's objects loaded) saves 50-60 ms of the command's
    wall time (measured on 2 cores; the collections were most of the exit).  Objects are still
    freed by reference counting and every ``atexit`` handler runs (HDF5's own, which closes any
    open file, included); only reference cycles are left to the operating system."""
    import gc

    rc = main()
    gc.freeze()
    sys.exit(rc)


if __name__ == "__main__":
    console_main()
