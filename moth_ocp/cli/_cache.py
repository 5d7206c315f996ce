"""`moth-ocp cache`: the compiled-kernel cache (Rodas4 integrator per parameter set, sparse network
kernels).  Location ``$MOTH_OCP_CACHE`` (default ~/.cache/moth_ocp); bounded, least recently used
first out, by ``$MOTH_OCP_CACHE_MAX_FILES`` (default 200) and ``$MOTH_OCP_CACHE_MAX_MB`` (default 500)."""

from __future__ import annotations

import argparse
import time


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.formatter_class = argparse.ArgumentDefaultsHelpFormatter
    g = p.add_mutually_exclusive_group()
    g.add_argument("--info", action="store_true", help="print the location, size and limits (the default)")
    g.add_argument("--clear", action="store_true", help="remove every cached kernel (rebuilt on next use)")
    g.add_argument("--prune", action="store_true", help="remove the least recently used beyond the limits")


def _mb(b: int) -> str:
    return f"{b / 1e6:.1f} MB"


def run(args: argparse.Namespace) -> int:
    from .._util import cache_info, clear_cache, prune_cache

    if args.clear:
        n = clear_cache()
        print(f"removed {n} cached kernel(s) from {cache_info()['directory']}")
        return 0
    if args.prune:
        gone = prune_cache()
        print(f"removed {len(gone)} least recently used kernel(s)")
    i = cache_info()
    when = (lambda t: time.strftime("%Y-%m-%d %H:%M", time.localtime(t)) if t else "-")
    print(f"directory   {i['directory']}  ($MOTH_OCP_CACHE)\n"
          f"kernels     {i['files']} file(s), {_mb(i['bytes'])}\n"
          f"limits      {i['max_files']} files, {_mb(i['max_bytes'])}  "
          f"($MOTH_OCP_CACHE_MAX_FILES, $MOTH_OCP_CACHE_MAX_MB; least recently used removed first)\n"
          f"last used   oldest {when(i['oldest_use'])}, newest {when(i['newest_use'])}")
    return 0
